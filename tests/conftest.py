import os

# Headless pygame everywhere in the suite: rgb_array rendering must never need a display.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
