import os
import sys

# Headless rendering for highway-env / pygame.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
sys.path.insert(0, os.path.dirname(__file__))

import torch  # noqa: E402

# Tiny tensors: one thread is much faster than several contending for 2 cores.
torch.set_num_threads(1)
