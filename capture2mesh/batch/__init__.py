"""Batch processing: many captures, each with its own work directory, on one machine or on Ray."""
