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
# OSMesa's llvmpipe rasterises in helper threads, one per core by default, which keep spinning after a frame
# is done: every evaluation and bench process renders in turn with a single-threaded policy, so the helpers
# only take cores from it (scripts/timing/rollouts.py: everything in a step, not only rendering, ran about a
# third slower with them). 0 rasterises in the calling thread.
os.environ.setdefault("LP_NUM_THREADS", "0")

SIM_META = "meta/hodor_sim.json"
"""Where `hodor sim record` writes a recording's seeds, noise levels and camera, inside the dataset."""
