"""Scoring metrics as pure numpy functions (no files, no CLI)."""
