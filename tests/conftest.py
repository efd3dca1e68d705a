import os

# Headless rendering for highway-env / pygame.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import torch

# Tiny tensors: one thread is much faster than several contending for 2 cores.
torch.set_num_threads(1)
