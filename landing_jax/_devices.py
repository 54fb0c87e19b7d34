"""Host devices: the CPU split into several XLA devices, over which `landing_jax.solve` shards.

With several local devices `landing_jax.solve` splits each batch over them
(`landing_jax.pipeline._sharding`): that is how it uses several GPUs, and host devices make the
same program run on a CPU (the tests use two to check the sharded solve). On a CPU, one device
with concurrent sub-batches (`landing_jax._concurrent`, `solve`'s default there) measured faster
than host devices, so nothing sets them up by default. Their number is fixed when JAX starts its
backends, by `XLA_FLAGS=--xla_force_host_platform_device_count=D`; `use_host_devices` sets it.
"""

import os
from collections.abc import MutableMapping

_FLAG = "xla_force_host_platform_device_count"


def usable_cores() -> int:
    """Return the number of cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _backends_started() -> bool:
    try:
        from jax._src import xla_bridge  # no public way to ask (jax 0.10)

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return False


def use_host_devices(count: int | None = None, environ: MutableMapping[str, str] | None = None) -> int:
    """Ask XLA for `count` host (CPU) devices. Must run before JAX starts its backends (before
    the first array is made; importing landing_jax or jax does not start them).

    **Arguments:**

    - `count`: the number of host devices; None (the default) takes LANDING_JAX_HOST_DEVICES
      if set, else one per usable core. 1 leaves XLA's default (one device).
    - `environ`: the environment to set XLA_FLAGS in (default: `os.environ`).

    **Returns:**
    The number of host devices asked for. An XLA_FLAGS that already sets a count is left alone,
    and its count returned.

    Raises RuntimeError if JAX's backends have started (the count can no longer change).
    """
    environ = os.environ if environ is None else environ
    flags = environ.get("XLA_FLAGS", "")
    for flag in flags.split():
        if _FLAG in flag:
            return int(flag.split("=")[-1])
    if count is None:
        text = environ.get("LANDING_JAX_HOST_DEVICES", "").strip()
        count = int(text) if text else usable_cores()
    if count < 1:
        raise ValueError(f"the number of host devices must be at least 1, not {count}")
    if count > 1:
        if environ is os.environ and _backends_started():
            raise RuntimeError("JAX's backends have started, so the host device count is fixed: call "
                               "use_host_devices() first, or set LANDING_JAX_HOST_DEVICES before starting Python")
        environ["XLA_FLAGS"] = f"{flags} --{_FLAG}={count}".strip()
    return count
