"""From an SDF to a clean, coloured, exportable mesh: extraction, cleanup, export."""
