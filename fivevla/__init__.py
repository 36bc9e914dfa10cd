"""FIVE-VLA model side (the only package that imports torch); see docs/fivevla.md.

Submodules: config, action, ram, modes, probes, backbone, vision, prompt, model, targets, raster,
train, predictor, demo, testing. Importing the package itself loads nothing heavy."""
