"""bubblebatch: directable air bubbles in water, simulated in batch for VFX pipelines.

Physics after Kim, Lee, Kim & Kim, "Controlling shapes of air bubbles in a multi-phase fluid
simulation" (The Visual Computer, 2012) and Hong et al., "Bubbles Alive" (SIGGRAPH 2008).
"""

__version__ = "0.2.0"
