"""Rendering: headless OpenGL (`gl`), the one-primitive renderer, camera trajectories (planned
or replayed), previews, and render jobs that write a dataset (`job`, `sim7`).

Only `renderer` imports pyrender/OpenGL, and only render workers import it."""
