import atexit
import os
import shutil
import tempfile

# Tests run on the CPU with a small thread footprint; they must never need a GPU.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Many tests (and the CLI and sweep-worker processes they start) compile the same programs: one
# persistent compilation cache for the session, inherited by the subprocesses through the
# environment, compiles each once. A cached executable is the one XLA compiled, so the numbers
# are the same; the cache is removed when the session ends.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="robustdrl-tests-jax-cache-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# pytest may have imported JAX already (the warning filters import robustdrl), so this process is
# told through its config as well; pytest-xdist's workers inherit the controller's cache.
import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")))
