"""SITL stub: a PX4-like MAVLink vehicle, airframe physics, sea and camera.

It must never import ``companion.pipeline``: sharing the controller's model would hide its errors.
"""
