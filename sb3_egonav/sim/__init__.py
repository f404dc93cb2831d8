"""The simulator: the only package that imports pybullet (in `world`, on first use).

Modules: `camera` (pinhole camera), `exactnav` (the exact geometry of box scenes: clearance,
swept motion, visibility-graph geodesics), `navgrid` (the raster navigation grid of mesh scenes
and the raster behind sampling and drawing),
`motion` (disk agent motion with sliding / stop collisions), `actuation_noise` (LoCoBot
models), `sensor_noise` (depth and RGB noise), `world` (pybullet scene building and rendering).
"""
