"""Jobs on a Dask distributed scheduler, in one place for sweeps and mocap libraries: connect
(one clear error when nothing answers), send the shared data to the workers once, run one task
per item and hand each result back as it arrives, or the error that lost it (a killed worker, a
lost connection: not the item's fault, so the caller may retry it)."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator, Sequence

from scenes.errors import InputError

#: How long connecting to a scheduler may take, s.
CONNECT_TIMEOUT_S = 20.0


def cluster_results(
    address: str,
    task: Callable,
    items: Sequence,
    names: Sequence[str],
    shared_name: str,
    shared,
) -> Iterator[tuple[object, object, Exception | None]]:
    """Run `task(item, **{shared_name: shared})` for every item on the scheduler at `address`
    (`shared` is scattered to all workers once). Yields (item, result, None), or (item, None,
    error) for an item whose task was lost, in the order they finish. `names[i]` starts item
    i's task key; a fresh session id ends it, so a re-run never meets the results of an earlier
    one. The client is closed when the iteration ends, also on an exception."""
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - a project dependency
        raise InputError("--cluster needs dask[distributed] installed") from None

    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S:g}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--cluster {address}: cannot reach the Dask scheduler ({exc})") from None
    session = uuid.uuid4().hex[:8]
    items = list(items)
    try:
        data = client.scatter(shared, broadcast=True, hash=False)
        futures = client.map(
            task, items, key=[f"{name}-{session}" for name in names], **{shared_name: data}
        )
        by_key = {f.key: item for f, item in zip(futures, items, strict=True)}
        for future in as_completed(futures):
            item = by_key[future.key]
            try:
                result = future.result()
            except Exception as exc:  # KilledWorker, lost connection: not the item's fault
                yield item, None, exc
                continue
            yield item, result, None
            future.release()
    finally:
        client.close()
