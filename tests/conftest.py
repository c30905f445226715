import atexit
import os
import shutil
import tempfile

# Headless pygame everywhere in the suite: rgb_array rendering must never need a display.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")

# Oracle solves go to one temporary cache for the whole run (shared by its tests and the commands they
# start), never into the user's own cache; it is removed when the run ends.
_CACHE = tempfile.mkdtemp(prefix="clarity_gym_test_cache_")
os.environ["CLARITY_GYM_CACHE"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
