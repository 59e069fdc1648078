import os

# Offscreen MuJoCo rendering without a display (Mesa's EGL, no GPU needed).
os.environ.setdefault("MUJOCO_GL", "egl")
