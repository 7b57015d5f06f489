import os

# Tests run on the CPU with a small thread footprint; they must never need a GPU.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
