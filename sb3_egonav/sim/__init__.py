"""The simulator: the only package that imports pybullet (in `world`, on first use).

Modules: `camera` (pinhole camera), `navgrid` (navigation grid, clearance, geodesic distance),
`motion` (disk agent motion with sliding / stop collisions), `actuation_noise` (LoCoBot
models), `sensor_noise` (depth and RGB noise), `world` (pybullet scene building and rendering).
"""
