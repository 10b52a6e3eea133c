"""The neural library: fields, encodings, rendering, losses, the Hi-NeuS refinement, training.

Every module takes an explicit device and typed configs; nothing here sets global torch state.
"""
