# Durable, content-addressed pair cache: <root>/<hash of scene+pair config>/ holds config.json, one
# deterministic raw .npy record per sample written atomically, append-only manifest logs with checksums.
"""Layout of one cache directory::

    <root>/<hash>/config.json              canonical config the hash was taken of (refused if different),
                                           including sample_format (SAMPLE_FORMAT)
    <root>/<hash>/samples/<key>.npy        one sample: input, target, [radiance], masks, meta (JSON)
    <root>/<hash>/manifest/<writer>.jsonl  one line per written sample: key, file, sha256, crc32 and
                                           bytes of the file, content (sha256 of the arrays)

Sample format 2 (`encode_sample`): one uncompressed .npy holding a single record of a packed
structured dtype, images channel-first float32, masks bool, meta JSON bytes. Equal arrays give equal
bytes (no compressor involved) and float32 is stored exactly (cached == on the fly, bit for bit). A
reader reads the file with one readinto, checks its crc32, and maps the fields in place (numpy views,
or torch views of a shared-memory buffer in DataLoader workers: nothing copied, nothing decoded).
One file per sample means one atomic rename per sample; readers need numpy only. Format 1 (npz,
DEFLATE 1) read 3.4x slower (experiments/data_format/README.md); its caches hash elsewhere and are
refused, when pointed at directly, with a rebuild message. Use `export_exr` to look at samples.

Checks: every training read checks length + crc32 (catches every error burst up to 32 bits, so every
changed byte; other damage except with probability 2**-32) and confirms a mismatch against the
sha256; `verify`, `fluidgan.generate` and prepare_data check the sha256. The manifest also keeps a
`content` hash of the arrays, so a repair that stores the same arrays in other bytes (compresslevel
> 0 gives zlib-build-dependent bytes) is recognised as the same sample and supersedes the entry.

Manifest: append-only logs, one per writer (generate shard), replayed on open. A sample is renamed
into place before its line is appended with one write(); a kill -9 leaves at most a truncated last
line, which replay drops (that sample is then regenerated and gets identical bytes). Rewriting one
manifest.json per sample would cost O(n) per sample and race between concurrent shards. Every line
carries `line`, the crc32 of its other fields: a damaged line (a flipped digit in its crc32 or
sha256) is dropped at replay like a truncated one, so its sample counts as missing and is
rendered again. A line with a higher `seq` supersedes an earlier one for the same key (a repair).

Concurrency: any number of processes may write one cache. Files appear by atomic rename only
(`fluidgan.report.write_atomic`); temporaries are named after their writer and only the writer's own
or provably stale ones (its writer is gone, `fluidgan.data.locks`) are ever removed; `generate`
takes a lock per sequence (``locks/``), so concurrent writers split the work and a waiting writer
says which lock it waits for. A read-only cache can be read and verified; writing to it raises
CacheError naming the path and the fix.
"""
from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from fluidgan.data.locks import FileLock, hold_owner_lock, owner_alive
from fluidgan.data.pairs import Pair, canonical_json, config_hash
from fluidgan.render.image_io import write_image
from fluidgan.report import process_token, temporary_owner, write_atomic

# On-disk sample format; part of every cache's hashed config, so a cache of another format is
# addressed by another hash (rebuilt) or, pointed at directly, refused with the difference.
SAMPLE_FORMAT = 2
SAMPLE_SUFFIX = ".npy"


class CacheError(RuntimeError):
    pass


class CacheConfigMismatch(CacheError):
    pass


class CorruptSample(CacheError):
    def __init__(self, key: str, path: Path, reason: str):
        super().__init__(f"cached sample {key} at {path} is corrupt: {reason}")
        self.key, self.path, self.reason = key, path, reason


class MissingSample(CacheError, KeyError):
    def __str__(self):
        return str(self.args[0])


def config_diff(cached: Any, requested: Any, prefix: str = "") -> list[str]:
    """Human-readable differences `path: cache=... requested=...` between two JSON-like configs."""
    if isinstance(cached, dict) and isinstance(requested, dict):
        out = []
        for k in sorted(set(cached) | set(requested)):
            p = f"{prefix}.{k}" if prefix else str(k)
            if k not in cached:
                out.append(f"{p}: cache=<absent> requested={requested[k]!r}")
            elif k not in requested:
                out.append(f"{p}: cache={cached[k]!r} requested=<absent>")
            else:
                out.extend(config_diff(cached[k], requested[k], p))
        return out
    return [] if cached == requested else [f"{prefix or '<root>'}: cache={cached!r} requested={requested!r}"]


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """`fluidgan.report.write_atomic`: temporary file named after this process, fsync, os.replace onto
    `path`, the umask's permissions (mkstemp alone gives 0600, which a cache shared by users cannot read)."""
    write_atomic(path, data)


_ERRNO_READ_ONLY = (errno.EACCES, errno.EPERM, errno.EROFS)


def _line_crc(entry: dict) -> int:
    """crc32 of a manifest entry without its `line` field (canonical JSON)."""
    return zlib.crc32(canonical_json({k: v for k, v in entry.items() if k != "line"}).encode())


def _well_formed(e: dict) -> bool:
    return (isinstance(e.get("key"), str) and isinstance(e.get("file"), str)
            and isinstance(e.get("bytes"), int) and isinstance(e.get("sha256"), str)
            and len(e["sha256"]) == 64 and isinstance(e.get("content"), str)
            and isinstance(e.get("crc32", 0), int) and isinstance(e.get("seq", 0), int)
            and ("line" not in e or e["line"] == _line_crc(e)))


def _members(pair: Pair) -> list[tuple[str, bytes]]:
    """(name, .npy bytes) of every array (C order, (H,W,3) layout) and the JSON meta, sorted by name:
    the layout-independent form `content_hash` is taken of."""
    arrays = dict(pair.arrays())
    arrays["meta"] = np.frombuffer(canonical_json(pair.meta).encode(), dtype=np.uint8)
    out = []
    for name in sorted(arrays):
        b = io.BytesIO()
        np.lib.format.write_array(b, np.ascontiguousarray(arrays[name]), allow_pickle=False)
        out.append((f"{name}.npy", b.getvalue()))
    return out


def content_hash(pair: Pair) -> str:
    """sha256 of the uncompressed members: equal for equal samples whatever format or zlib stored them."""
    h = hashlib.sha256()
    for name, data in _members(pair):
        h.update(name.encode() + b"\0" + len(data).to_bytes(8, "little") + data)
    return h.hexdigest()


# (H,W,3) float32, stored channel-first (3,H,W); radiance and background only when the pair has them
_IMAGES = ("input", "target", "radiance", "background")
_MASKS = ("mask", "input_mask")  # (H,W) bool
_OPTIONAL_MASKS = ("mesh_mask",)  # (H,W) bool, stored only when the pair has it (PairSettings.mesh_input)
_NPY_MAGIC = b"\x93NUMPY"
_LAYOUTS: dict[bytes, tuple[int, np.dtype]] = {}  # header bytes -> (record offset, dtype)


def _record_dtype(pair: Pair, meta_len: int) -> np.dtype:
    h, w = pair.mask.shape
    fields = [(n, "<f4", (3, h, w)) for n in _IMAGES if pair.arrays().get(n) is not None]
    fields += [(n, "?", (h, w)) for n in _MASKS + _OPTIONAL_MASKS if getattr(pair, n) is not None]
    fields += [("meta", "u1", (meta_len,))]
    return np.dtype(fields)  # packed: float fields first, so every float sits 4-byte aligned


def encode_sample(pair: Pair, compresslevel: int = 0) -> bytes:
    """Serialize a Pair to deterministic bytes (same arrays and meta -> same bytes).

    Format 2 (`SAMPLE_FORMAT`): one .npy file holding a single record of a packed structured dtype:
    input/target[/radiance][/background] as (3,H,W) float32 (channel-first, as the network takes them), mask and
    input_mask as (H,W) bool, meta as canonical JSON bytes. numpy pads the header to 64 bytes, so a
    reader maps every field straight out of the file buffer (`decode_sample`, no copy, no parsing but
    the header). compresslevel 1..9 zlib-compresses those bytes (smaller, ~10x slower to read; then
    the bytes depend on the zlib build, `content_hash` does not); 0 (default) stores them raw."""
    if not (0 <= compresslevel <= 9):
        raise ValueError(f"compresslevel must be in 0..9, got {compresslevel}")
    meta = canonical_json(pair.meta).encode()
    rec = np.zeros((), dtype=_record_dtype(pair, len(meta)))
    for n in _IMAGES:
        a = pair.arrays().get(n)
        if a is not None:
            if a.shape != pair.mask.shape + (3,) or a.dtype != np.float32:
                raise ValueError(f"{n} must be (H,W,3) float32 with (H,W)={pair.mask.shape}, got "
                                 f"{a.shape} {a.dtype}")
            rec[n] = a.transpose(2, 0, 1)
    for n in _MASKS + tuple(m for m in _OPTIONAL_MASKS if getattr(pair, m) is not None):
        a = getattr(pair, n)
        if a.shape != pair.mask.shape or a.dtype != np.bool_:
            raise ValueError(f"{n} must be (H,W) bool with (H,W)={pair.mask.shape}, got {a.shape} {a.dtype}")
        rec[n] = a
    rec["meta"] = np.frombuffer(meta, np.uint8)
    b = io.BytesIO()
    np.lib.format.write_array(b, rec, version=(1, 0), allow_pickle=False)
    data = b.getvalue()
    return zlib.compress(data, compresslevel) if compresslevel else data


def sample_layout(data) -> tuple[int, np.dtype] | None:
    """(byte offset of the record, record dtype) of raw format-2 sample bytes, None for a compressed
    sample. Field `name` then starts at offset + dtype.fields[name][1] (float fields 4-byte aligned)."""
    mv = memoryview(data)
    if bytes(mv[:6]) != _NPY_MAGIC:
        return None
    head = bytes(mv[:10 + int.from_bytes(mv[8:10], "little")])  # magic, version, header (v1.0)
    known = _LAYOUTS.get(head)
    if known is not None and known[0] + known[1].itemsize == len(mv):
        return known  # same header as an earlier sample: skip numpy's header parser (~0.1 ms)
    hdr = io.BytesIO(head)
    version = np.lib.format.read_magic(hdr)
    if version != (1, 0):
        raise ValueError(f"sample header version {version}, expected (1, 0)")
    shape, fortran, dtype = np.lib.format.read_array_header_1_0(hdr)
    if shape != () or fortran or dtype.names is None or "meta" not in dtype.names:
        raise ValueError(f"not a format-{SAMPLE_FORMAT} sample record: shape {shape}, dtype {dtype}")
    if hdr.tell() + dtype.itemsize != len(mv):
        raise ValueError(f"sample record of {dtype.itemsize} bytes at {hdr.tell()} does not fill the "
                         f"{len(mv)} bytes given")
    if len(_LAYOUTS) >= 256:
        _LAYOUTS.clear()
    _LAYOUTS[head] = (hdr.tell(), dtype)
    return hdr.tell(), dtype


def decode_sample(data) -> Pair:
    """Inverse of `encode_sample`. `data`: bytes (arrays come out read-only) or a bytearray /
    writable buffer (arrays are writable views of it: zero copy). input/target/radiance come out as
    (H,W,3) views of the stored (3,H,W) planes (`.transpose(2, 0, 1)` of them is contiguous)."""
    layout = sample_layout(data)
    if layout is None:
        data = bytearray(zlib.decompress(data))  # a compressed sample (compresslevel > 0)
        layout = sample_layout(data)
    offset, dtype = layout
    rec = np.frombuffer(data, dtype=dtype, count=1, offset=offset)[0]
    meta = json.loads(rec["meta"].tobytes().decode())
    img = {n: rec[n].transpose(1, 2, 0) if n in dtype.names else None for n in _IMAGES}
    opt = {n: rec[n] for n in _OPTIONAL_MASKS if n in dtype.names}
    return Pair(img["input"], img["target"], rec["mask"], rec["input_mask"], meta, img["radiance"],
                background=img["background"], **opt)


def _replay(log: Path) -> tuple[list[dict], int]:
    """Entries of one manifest log and the number of lines dropped: truncated, unreadable, or damaged
    (their `line` checksum, or the type of a field, does not match)."""
    entries, dropped = [], 0
    raw = log.read_bytes()
    for line in raw.split(b"\n"):
        if not line.strip():
            continue
        try:
            e = json.loads(line)
            if not isinstance(e, dict) or not _well_formed(e):
                raise ValueError
        except ValueError:
            dropped += 1
            continue
        entries.append(e)
    return entries, dropped


class PairCache:
    """A content-addressed store of rendered pairs for one config.

    root: cache root (a directory of hash-named caches) or an existing cache directory (one that
    holds config.json), which is then checked against `config`. config: JSON-able dict of everything
    that fixes sample contents (scene, pair settings). Raises CacheConfigMismatch, with the differing
    keys, when the directory was built for another config. Safe for concurrent writers that write
    disjoint keys under distinct `writer` names.
    """

    def __init__(self, root, config: dict, create: bool = True, compresslevel: int = 0):
        if not (0 <= compresslevel <= 9):
            raise ValueError(f"compresslevel must be in 0..9, got {compresslevel}")
        self.compresslevel = compresslevel
        self.config = json.loads(canonical_json(config))
        fmt = self.config.setdefault("sample_format", SAMPLE_FORMAT)
        if fmt != SAMPLE_FORMAT:
            raise CacheConfigMismatch(f"config asks for sample_format {fmt!r}; this code reads and "
                                      f"writes sample_format {SAMPLE_FORMAT} only")
        self.hash = config_hash(self.config)
        root = Path(root)
        for p in (root, *root.parents):
            if p.exists() and not p.is_dir():
                raise CacheError(f"cache_dir {root} is not a directory ({p} is a file): set cache_dir "
                                 f"to a directory, e.g. cache_dir={root.parent / (root.name + '_cache')}")
            if p.exists():
                break
        self.path = root if (root / "config.json").is_file() else root / self.hash
        cfg_file = self.path / "config.json"
        if (self.path / "samples").exists() and not (self.path / "samples").is_dir():
            raise CacheError(f"cache {self.path} is damaged: samples is not a directory; move it away "
                             "and run python -m fluidgan.generate again")
        if cfg_file.is_file():
            stored = json.loads(cfg_file.read_text())
            if stored.get("sample_format") != SAMPLE_FORMAT:
                raise CacheConfigMismatch(
                    f"cache {self.path} holds samples of format {stored.get('sample_format', 1)!r}; this "
                    f"code reads format {SAMPLE_FORMAT} only: rebuild it (python -m fluidgan.generate "
                    "with the same settings, or point cache_dir at the cache root)")
            if stored != self.config:
                diff = "\n  ".join(config_diff(stored, self.config))
                raise CacheConfigMismatch(
                    f"cache {self.path} was built for another config (hash "
                    f"{config_hash(stored)}, requested {self.hash}); differences:\n  {diff}")
        elif create:
            try:
                (self.path / "samples").mkdir(parents=True, exist_ok=True)
                (self.path / "manifest").mkdir(exist_ok=True)
                atomic_write_bytes(cfg_file, (json.dumps(self.config, indent=2, sort_keys=True) + "\n").encode())
            except OSError as e:
                if e.errno not in _ERRNO_READ_ONLY:
                    raise
                raise self._read_only_error(e, "a new cache") from None
        else:
            raise CacheError(f"no cache for config {self.hash} under {root}")
        self._manifest: dict[str, dict] | None = None
        self.dropped_lines = 0
        self.duplicate_entries = 0
        self._opened_logs: set[str] = set()
        self._inflight: set[str] = set()

    # --- manifest ---------------------------------------------------------------------------
    def manifest(self, refresh: bool = False) -> dict[str, dict]:
        """key -> {key, file, sha256, bytes, content[, seq]}: the replayed union of all manifest logs
        (a line with a higher `seq` supersedes: the same content re-encoded by another zlib)."""
        if self._manifest is None or refresh:
            m, dropped, dup = {}, 0, 0
            for log in sorted((self.path / "manifest").glob("*.jsonl")):
                entries, d = _replay(log)
                dropped += d
                for e in entries:
                    old = m.get(e["key"])
                    if old is not None:
                        dup += 1
                        if old.get("seq", 0) > e.get("seq", 0):
                            continue  # a repair (re-encoding, damaged line) already supersedes this line
                        if old["content"] != e["content"] and old.get("seq", 0) == e.get("seq", 0):
                            raise CacheError(f"manifest logs disagree on {e['key']}: content "
                                             f"{old['content']} vs {e['content']} ({log.name})")
                    m[e["key"]] = e
            self._manifest, self.dropped_lines, self.duplicate_entries = m, dropped, dup
        return self._manifest

    def __contains__(self, key: str) -> bool:
        return key in self.manifest()

    def __len__(self) -> int:
        return len(self.manifest())

    def sample_path(self, key: str) -> Path:
        return self.path / "samples" / f"{key}{SAMPLE_SUFFIX}"

    # --- write / read -----------------------------------------------------------------------
    def write(self, key: str, pair: Pair, writer: str = "main") -> dict:
        """Store `pair` under `key` atomically and append its manifest line (log `writer`.jsonl).
        A key already in the manifest must come out with the same checksum (determinism check)."""
        data = encode_sample(pair, self.compresslevel)
        entry = {"key": key, "file": f"samples/{key}{SAMPLE_SUFFIX}",
                 "sha256": hashlib.sha256(data).hexdigest(), "crc32": zlib.crc32(data),
                 "bytes": len(data), "content": content_hash(pair)}
        known = self.manifest().get(key)
        # same bytes as the manifest line says but another content hash: the line's content field is
        # damaged (the bytes decide), not the rendering
        if (known is not None and known["content"] != entry["content"]
                and known["sha256"] != entry["sha256"]):
            raise CacheError(f"re-rendered sample {key} differs from its manifest entry "
                             f"(content sha256 {entry['content']} vs {known['content']}): rendering is "
                             "not deterministic or the config hash misses a setting")
        self._write_file(self.sample_path(key), data)
        if known is not None and any(known.get(k) != entry[k] for k in entry):
            # same content, other bytes (another compressor) or a damaged line: supersede it
            entry["seq"] = known.get("seq", 0) + 1
            known = None
        if known is None:
            entry["line"] = _line_crc(entry)
            line = (json.dumps(entry, sort_keys=True) + "\n").encode()
            log = self.path / "manifest" / f"{writer}.jsonl"
            if writer not in self._opened_logs:
                # a writer killed mid-line left no newline: start a fresh line, replay drops the stub
                if log.is_file() and log.stat().st_size and not log.read_bytes().endswith(b"\n"):
                    line = b"\n" + line
                self._opened_logs.add(writer)
            try:
                fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
            except OSError as e:
                if e.errno not in _ERRNO_READ_ONLY:
                    raise
                raise self._read_only_error(e, f"sample {key}") from None
            try:
                os.write(fd, line)
                os.fsync(fd)
            finally:
                os.close(fd)
            self.manifest()[key] = entry
        return entry

    def read_bytes(self, key: str, verify: bool = True, check: str = "sha256", alloc=None):
        """Raw bytes of a sample, read with readinto into a fresh writable buffer (a bytearray, or
        `alloc(size)`: any writable contiguous uint8 buffer, e.g. a NumPy view of shared memory),
        checked against its manifest length and checksum (CorruptSample if not). check: "sha256"
        (cryptographic, ~1.5 GB/s), "crc32" (~5 GB/s: every training read; catches every error burst
        of up to 32 bits, so every changed byte, and any other damage but with probability 2**-32; a
        mismatch is confirmed against the sha256 before it is raised) or "full" (crc32, sha256 and the
        content hash of the decoded arrays must all match the manifest line: `verify`,
        `fluidgan.generate` and prepare_data, so a line with any damaged field is found there and
        repaired, not at every training read)."""
        if check not in ("sha256", "crc32", "full"):
            raise ValueError(f"check must be 'sha256', 'crc32' or 'full', got {check!r}")
        entry = self.manifest().get(key)
        if entry is None:
            raise MissingSample(f"sample {key} is not in cache {self.path} "
                                f"({len(self.manifest())} samples; run python -m fluidgan.generate)")
        path = self.path / entry["file"]
        try:
            with open(path, "rb", buffering=0) as f:
                size = os.fstat(f.fileno()).st_size
                data, n = (bytearray(size) if alloc is None else alloc(size)), 0
                view = memoryview(data)
                while n < size:
                    got = f.readinto(view[n:])
                    if not got:
                        break  # shrank while reading: the length check below reports it
                    n += got
                del view
                data = data if n == size else bytes(data[:n])
        except FileNotFoundError:
            raise CorruptSample(key, path, "file is missing") from None
        if verify:
            if len(data) != entry["bytes"]:
                raise CorruptSample(key, path, f"{len(data)} bytes, manifest says {entry['bytes']}")
            crc = "" if check == "sha256" or "crc32" not in entry else zlib.crc32(data)
            if crc == entry.get("crc32") and check == "crc32":
                return data
            digest = hashlib.sha256(data).hexdigest()
            if digest != entry["sha256"]:
                crc_note = f"crc32 {crc:08x}, manifest says {entry['crc32']:08x}; " if crc != "" else ""
                raise CorruptSample(key, path, f"{crc_note}sha256 {digest}, manifest says {entry['sha256']}")
            if crc != "" and crc != entry.get("crc32"):
                raise CorruptSample(key, path, f"crc32 {crc:08x}, manifest says {entry['crc32']:08x} "
                                    "(sha256 matches: the manifest line is damaged)")
            if check == "full":
                content = content_hash(decode_sample(bytes(data)))
                if content != entry["content"]:
                    raise CorruptSample(key, path, f"content {content}, manifest says {entry['content']} "
                                        "(sha256 matches: the manifest line is damaged)")
        return data

    def read(self, key: str, verify: bool = True, check: str = "crc32") -> Pair:
        """The stored Pair of `key` (arrays are writable views of a fresh buffer: no copy); never
        returns a sample whose length or checksum (`read_bytes` `check`) does not match."""
        return decode_sample(self.read_bytes(key, verify, check))

    def verify(self, keys: Iterable[str] | None = None) -> dict[str, str]:
        """Check files against the manifest: {key: reason} for every missing or corrupt sample."""
        bad = {}
        for key in (self.manifest() if keys is None else keys):
            try:
                self.read_bytes(key, verify=True, check="full")
            except (CorruptSample, MissingSample) as e:
                bad[key] = getattr(e, "reason", "not in manifest")
        return bad

    def _write_file(self, path: Path, data: bytes) -> None:
        """write_atomic into the cache; this process holds its owner lock (`fluidgan.data.locks`) and
        its temporary is marked in flight; a read-only cache raises CacheError naming path and fix."""
        try:
            hold_owner_lock(self.path / "locks")
            self._inflight.add(path.name)
            try:
                write_atomic(path, data)
            finally:
                self._inflight.discard(path.name)
        except OSError as e:
            if e.errno not in _ERRNO_READ_ONLY:
                raise
            raise self._read_only_error(e, path.name) from None

    def _read_only_error(self, err: OSError, what: str) -> CacheError:
        return CacheError(f"cache {self.path} is not writable ({err.strerror}: {err.filename or self.path}); "
                          f"cannot write {what}: make it writable (chmod -R u+w {self.path}) or set "
                          "cache_dir to a writable directory (a complete read-only cache can still be "
                          "read: generate_missing=false)")

    def require_writable(self, what: str) -> None:
        """Raise CacheError (path and fix) unless this process can create files in the cache."""
        try:
            hold_owner_lock(self.path / "locks")
        except OSError as e:
            if e.errno not in _ERRNO_READ_ONLY:
                raise
            raise self._read_only_error(e, what) from None

    def sequence_lock(self, sequence_seed: int, writer: str = "main") -> FileLock:
        """The lock (`fluidgan.data.locks.FileLock`, not yet taken) a writer holds while it checks and
        fills the samples of one simulated sequence."""
        return FileLock(self.path / "locks" / f"sequence_{int(sequence_seed):09d}.lock",
                        f"writer {writer} filling sequence {sequence_seed}")

    def remove_stale_temporaries(self, keys: Iterable[str]) -> int:
        """Delete temporary files of `keys` that this process left (none in flight) or whose writer
        is provably gone (`fluidgan.data.locks.owner_alive`); another live writer's are kept."""
        n, mine = 0, process_token()
        for key in keys:
            name = f"{key}{SAMPLE_SUFFIX}"
            for tmp in (self.path / "samples").glob(f".{name}~*.tmp"):
                owner = temporary_owner(tmp.name)
                if owner is None:
                    continue
                if owner == mine and name in self._inflight:
                    continue
                if owner == mine or not owner_alive(owner, self.path / "locks"):
                    tmp.unlink(missing_ok=True)
                    n += 1
        return n

    def export_exr(self, key: str, out_dir) -> list[Path]:
        """Write one sample's images as EXR files (for viewing) through fluidgan.render.image_io."""
        pair, out = self.read(key), []
        for name, arr in pair.arrays().items():
            p = Path(out_dir) / f"{key}_{name}.exr"
            write_image(p, arr.astype(np.float32))
            out.append(p)
        return out
