# Fill a pair cache with the samples it lacks: per-sequence locks beside other writers, checksum
# verification of what is there, repair of damaged samples; resumable after a kill.
from __future__ import annotations

from fluidgan.data.cache import CacheError, CorruptSample, PairCache
from fluidgan.data.pairs import sample_key
from fluidgan.data.source import Key, PairFactory
from fluidgan.progress import Progress


def fill_cache(cache: PairCache, factory: PairFactory, keys: list[Key], writer: str = "main",
               progress: bool = True, verify: bool = True, message=None) -> dict[str, int]:
    """Write every key of `keys` the cache lacks; with `verify`, check present samples against their
    manifest line (crc32 and sha256) and re-render those that fail (the result must match the
    manifest). Returns counts written/skipped/repaired.

    Safe beside other writers of the same cache: each sequence is checked and filled under its lock
    (`PairCache.sequence_lock`), sequences another writer holds are done last (by then usually
    skipped), and a writer left with only locked sequences waits, telling `message` (default: stderr)
    which lock, which process holds it and since when. A read-only cache is only checked: CacheError
    (path and fix) when anything would need writing. `progress`: a bar on a terminal, a log line
    every few seconds otherwise (fluidgan.progress)."""
    groups: dict[int, list[Key]] = {}
    for k in keys:
        groups.setdefault(k[0], []).append(k)
    stats = {"written": 0, "skipped": 0, "repaired": 0}
    try:
        cache.require_writable(f"{len(keys)} samples")
    except CacheError:
        todo, _ = _missing_or_corrupt(cache, keys, verify, refresh=True)
        if todo:
            raise
        stats["skipped"] = len(keys)
        return stats
    pending = list(groups)
    with Progress(len(keys), f"cache {cache.hash}", enabled=progress) as bar:
        while pending:
            seq, lock = _next_sequence(cache, pending, writer, message)
            try:
                _fill_sequence(cache, factory, groups[seq], writer, verify, stats, bar)
            finally:
                lock.release()
            pending.remove(seq)
    dropped = cache.dropped_lines
    if dropped:
        stats["damaged_manifest_lines"] = dropped
    return stats


def _next_sequence(cache: PairCache, pending: list[int], writer: str, message):
    """(sequence, its acquired lock): one nobody else holds, else wait for the first (saying what for)."""
    for s in pending:
        lk = cache.sequence_lock(s, writer)
        if lk.acquire(blocking=False):
            return s, lk
    lock = cache.sequence_lock(pending[0], writer)
    lock.acquire(blocking=True, message=message)
    return pending[0], lock


def _fill_sequence(cache: PairCache, factory: PairFactory, ks: list[Key], writer: str, verify: bool,
                   stats: dict[str, int], bar: Progress) -> None:
    cache.remove_stale_temporaries(sample_key(*k) for k in ks)
    todo, repaired = _missing_or_corrupt(cache, ks, verify, refresh=True)
    for k in todo:  # in frame order: the sequence is simulated once
        cache.write(sample_key(*k), factory.render(k), writer=writer)
        bar.advance()
    stats["written"] += len(todo) - repaired
    stats["repaired"] += repaired
    stats["skipped"] += len(ks) - len(todo)
    bar.advance(len(ks) - len(todo))


def _missing_or_corrupt(cache: PairCache, keys: list[Key], verify: bool, refresh: bool):
    """(keys to render, how many of them are repairs): keys not in the (re-read) manifest, and with
    `verify` those whose file fails its manifest line (length, crc32, sha256)."""
    manifest = cache.manifest(refresh=refresh)
    todo, repaired = [], 0
    for k in keys:
        name = sample_key(*k)
        if name not in manifest:
            todo.append(k)
        elif verify:
            try:
                cache.read_bytes(name, check="full")
            except CorruptSample:
                todo.append(k)
                repaired += 1
    return todo, repaired
