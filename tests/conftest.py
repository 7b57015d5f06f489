import os
import shutil
from pathlib import Path

# Tests run on the CPU with a small thread footprint; they must never need a GPU.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Most of the suite's time is XLA compiling the same programs. One persistent compilation cache,
# kept between sessions and inherited by every process the tests start, compiles each program once
# per machine: a contributor's first run fills it, later runs find their executables there. JAX
# keys an entry on the program, the compile options and the jax/XLA versions, and a cached
# executable is the one XLA compiles, so the numbers are the same. JAX_COMPILATION_CACHE_DIR
# chooses another folder (an empty one for a cold run).
CACHE_LIMIT_BYTES = 2 * 1024**3


def _fresh_if_large(folder: Path) -> None:
    """Empty the cache when it has grown past CACHE_LIMIT_BYTES (programs of older code pile up);
    JAX's own size limit would lock and account for every entry, slowing every compile."""
    try:
        size = sum(entry.stat().st_size for entry in os.scandir(folder) if entry.is_file())
    except OSError:
        return
    if size > CACHE_LIMIT_BYTES:
        shutil.rmtree(folder, ignore_errors=True)


if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(base / "robustdrl" / "jax-test-cache")
    _fresh_if_large(Path(os.environ["JAX_COMPILATION_CACHE_DIR"]))
# Every program is kept, the single operations of the tests that run JAX op by op included: each is
# a compile of a few milliseconds but there are thousands, and reading one back is cheaper (the
# math tests take 40% less time from a warm cache, for a few megabytes of disk).
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# pytest may have imported JAX already (the warning filters import robustdrl), so this process is
# told through its config as well; pytest-xdist's workers inherit the controller's cache.
import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
