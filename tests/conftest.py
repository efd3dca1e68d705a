import os
import sys

# Headless rendering for highway-env / pygame.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
sys.path.insert(0, os.path.dirname(__file__))
