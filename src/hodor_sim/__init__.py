"""Simulation for the HODOR Franka Kitchen benchmark.

`hodor_sim.kitchen` wraps FrankaKitchen-v1 (single task, fixed camera, seeded noise) and
`hodor_sim.experts` holds the scripted experts that record demonstrations. Both import
gymnasium-robotics and MuJoCo, so they are not imported here.
"""
