"""Headless rendering of hand images: renderer (GL over EGL, ray-casting fallback), skin and
lights, backgrounds and camera effects, and the composition of one photograph."""
