"""Shapes as signed distances on grids, the eikonal update and the sparse grids' tile size: the bottom
layer that the water, the colliders, the still water, the control targets and the exports all build on."""
