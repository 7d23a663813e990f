"""Shapes as signed distances on grids: the bottom layer that the water, the colliders, the still water
and the control targets all build on."""
