"""`cluster=` arguments: a `Cluster` to use as it is, or a spec string to start or join for one call."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from ._engine import Cluster, connect


@contextlib.contextmanager
def using(cluster: Cluster | str, **connect_options: Any) -> Iterator[Cluster]:
    """Yield `cluster` itself, or a `Cluster` connected to for the `with` block (from a spec
    such as "local:2" or a scheduler address, `connect`) and closed after it."""
    if isinstance(cluster, Cluster):
        yield cluster
        return
    with connect(cluster, **connect_options) as connected:
        yield connected
