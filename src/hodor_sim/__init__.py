"""Simulation for the HODOR Franka Kitchen benchmark.

`hodor_sim.kitchen` wraps FrankaKitchen-v1 (single task, fixed camera, seeded noise) and
`hodor_sim.experts` holds the scripted experts that record demonstrations. Both import
gymnasium-robotics and MuJoCo, so they are not imported here.
"""

import os

# Headless default: without a display MuJoCo's default GLFW backend cannot render. MuJoCo reads the variable
# when it is first imported, which every module of this package may be the first to do; an explicit
# MUJOCO_GL (egl on a GPU machine) wins.
os.environ.setdefault("MUJOCO_GL", "osmesa")

SIM_META = "meta/hodor_sim.json"
"""Where `hodor sim record` writes a recording's seeds, noise levels and camera, inside the dataset."""
