"""The paper's metrics: Chamfer distance (DTU protocol), F-score, visual-hull culling and Noise%."""
