"""The bundled example capture: a procedurally textured object rendered as a phone-like orbit."""
