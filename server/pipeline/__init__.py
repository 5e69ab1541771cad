"""Vision pipeline: segmentation (SAM family), description (DINO ViT), detection, tracking.

Knows nothing of flight, the web or the simulator.
"""
