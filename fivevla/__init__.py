"""FIVE-VLA model side (the only package that imports torch)."""
