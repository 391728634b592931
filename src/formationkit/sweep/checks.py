"""What a resumed sweep may trust of its store: sizes and checksums recorded as it is written.

A store holds two kinds of files.

* Its layout (every ``zarr.json``, the coordinates, ``chunk_runs``), written once with the
  store: the attributes of the group ``checks`` (``checks/zarr.json``) record each file's size
  and CRC-32, and the sweep's digest. A layout file that differs is rewritten from the plan,
  of which the layout is a pure function.
* Its rows. Each data array (metrics, failures, trajectories) is cut along ``run`` into Zarr
  chunks of R runs; the files of every array for runs ``[jR, (j+1)R)`` form *tile* ``(R, j)``.
  After a sweep chunk's rows are written, and before its commit flag, the sidecar of every
  tile the chunk touched (the attributes of the group ``checks/R-j``) is rewritten
  atomically: the size and
  CRC-32 of each array's file in the tile (``[-1, 0]`` where Zarr wrote no file because every
  value is the fill value) and the sweep chunks whose rows the tile holds.

A resume trusts a committed chunk only if every tile it touches has a readable sidecar that
lists it and whose files are exactly as recorded. A tile that differs from its sidecar (or has
files and no readable sidecar) is removed, sidecar and files, and every chunk it touches is
recomputed: a store never mixes trusted rows with rows read from missing or damaged files.

Checking a checksum means reading the file. :class:`Files` keeps, beside the store in
``DIR/.sweep.zarr.verified.json``, each file's (size, mtime, ctime, inode) with the checksum
read last time, and rereads only a file whose stat has changed since; a resume of an intact
store reads none of its chunk files for the checks. The cache is not part of the store (it
would make a resumed store differ from an uninterrupted one); losing it costs one reread.
"""

from __future__ import annotations

import json
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from formationkit.atomic import write_text

CHECKS = "checks"
LAYOUT = f"{CHECKS}/zarr.json"
"""The layout record: the attributes of the group ``checks``. Every record is a Zarr group's
metadata, so the store stays a Zarr hierarchy that any reader walks without a warning."""
CACHE = ".sweep.zarr.verified.json"
ABSENT = (-1, 0)
"""The state of a file that does not exist."""


def _dump(data) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":")) + "\n"


def write_record(path: Path, data: dict) -> None:
    """Write a record (the layout's, a sidecar) atomically: a Zarr group with ``data`` as its
    attributes, in one canonical form."""
    write_text(path, _dump({"attributes": data, "node_type": "group", "zarr_format": 3}))


def read_record(path: Path) -> tuple[dict | None, str]:
    """A record's attributes and ``""``, or ``None`` and ``"missing"`` or ``"unreadable"``."""
    try:
        data = json.loads(Path(path).read_text())["attributes"]
    except (FileNotFoundError, NotADirectoryError):
        return None, "missing"
    except (OSError, ValueError, KeyError, TypeError):
        return None, "unreadable"
    return (data, "") if isinstance(data, dict) else (None, "unreadable")


class Files:
    """Sizes and CRC-32s of a store's files, each read again only if its stat has changed."""

    def __init__(self, store: Path, cached: bool = True):
        self.store = Path(store)
        self.path = self.store.parent / CACHE
        try:
            cache = json.loads(self.path.read_text()) if cached else {}
        except (OSError, ValueError):
            cache = {}
        self.cache = cache if isinstance(cache, dict) else {}
        self.bytes_read = 0

    def state(self, rel: str) -> tuple[int, int]:
        """``(size, crc32)`` of the file ``rel`` of the store, or :data:`ABSENT`."""
        path = self.store / rel
        try:
            st = os.stat(path)
        except (FileNotFoundError, NotADirectoryError):
            self.cache.pop(rel, None)
            return ABSENT
        hit = self.cache.get(rel)
        key = [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]
        if isinstance(hit, list) and len(hit) == 5 and hit[:4] == key:
            return hit[0], hit[4]
        try:
            with open(path, "rb") as f:
                st = os.fstat(f.fileno())
                data = f.read()
        except IsADirectoryError:
            return len(rel), -2  # a folder where a file belongs: matches no record
        crc = zlib.crc32(data)
        self.bytes_read += len(data)
        self.cache[rel] = [len(data), st.st_mtime_ns, st.st_ctime_ns, st.st_ino, crc]
        return len(data), crc

    def save(self) -> None:
        """Write the cache beside the store (a failure only costs a reread next time)."""
        try:
            write_text(self.path, json.dumps(self.cache, separators=(",", ":")))
        except OSError:  # pragma: no cover
            pass


def all_files(root: Path) -> list[str]:
    """Every file under ``root``, relative to it, sorted."""
    found = []
    for folder, _, names in os.walk(root):
        for name in names:
            found.append(os.path.relpath(os.path.join(folder, name), root).replace(os.sep, "/"))
    return sorted(found)


def write_layout(store: Path, identity: dict) -> Files:
    """The layout record: ``identity`` and the size and CRC-32 of every file now in
    ``store`` (a freshly written layout); returns the files read, to cache."""
    files = Files(store, cached=False)
    states = {rel: list(files.state(rel)) for rel in all_files(store) if rel != LAYOUT}
    write_record(store / LAYOUT, {**identity, "files": states})
    files.state(LAYOUT)
    return files


def read_layout(store: Path) -> dict | None:
    """The layout record, or ``None`` if it is missing or unreadable."""
    data, _ = read_record(Path(store) / LAYOUT)
    files = data.get("files") if data is not None else None
    if not isinstance(files, dict) or not all(_pair(v) for v in files.values()):
        return None
    return data


def _pair(value) -> bool:
    return isinstance(value, list) and len(value) == 2 and all(type(x) is int for x in value)


def clean_temporaries(store: Path) -> None:
    """Remove the temporary files a killed write leaves: Zarr's ``*.partial``, ours ``.*.tmp``."""
    for rel in all_files(store):
        name = rel.rsplit("/", 1)[-1]
        if name.endswith(".partial") or (name.startswith(".") and name.endswith(".tmp")):
            (store / rel).unlink(missing_ok=True)


def sidecar(r: int, j: int) -> str:
    return f"{CHECKS}/{r}-{j}/zarr.json"


def tile_files(arrays: dict[str, int], j: int) -> dict[str, str]:
    """Each array's file (Zarr v3's default chunk keys) in tile ``j``; ``arrays``: name -> ndim."""
    return {name: f"{name}/c/{j}" + "/0" * (ndim - 1) for name, ndim in arrays.items()}


def _read_sidecar(path: Path) -> tuple[dict | None, str]:
    data, why = read_record(path)
    if data is None:
        return None, why
    ok = (
        isinstance(data.get("chunks"), list)
        and all(type(k) is int for k in data["chunks"])
        and isinstance(data.get("files"), dict)
        and all(_pair(v) for v in data["files"].values())
    )
    return (data, "") if ok else (None, "unreadable")


@dataclass
class Trust:
    """What a resume may trust, and what it must remove and recompute first."""

    listed: dict = field(default_factory=dict)  # sound tile -> chunks whose rows it holds
    recompute: set = field(default_factory=set)  # committed chunks that cannot be trusted
    damaged: list = field(default_factory=list)  # what was found wrong, for the message
    remove: list = field(default_factory=list)  # files to remove before the chunks rerun


def _tiles_of(first: int, end: int, r: int) -> range:
    return range(first // r, (end - 1) // r + 1)


def verify(store: Path, chunks, n_runs: int, tiles: dict, flags, files: Files) -> Trust:
    """Check every tile against its sidecar, then every committed chunk against its tiles.

    ``chunks``: ``(first, end)`` runs per sweep chunk; ``tiles``: R -> {array: ndim};
    ``flags``: per chunk, whether its commit flag is set.
    """
    trust = Trust()
    touching: dict[tuple[int, int], list[int]] = {}
    for k, (first, end) in enumerate(chunks):
        for r in tiles:
            for j in _tiles_of(first, end, r):
                touching.setdefault((r, j), []).append(k)
    for r, arrays in tiles.items():
        for j in range(-(-n_runs // r)):
            side, why = _read_sidecar(store / sidecar(r, j))
            states = {rel: files.state(rel) for rel in tile_files(arrays, j).values()}
            present = [rel for rel, s in states.items() if s != ABSENT]
            if side is None:
                bad = [f"{sidecar(r, j)} ({why})"] if present or why != "missing" else []
            else:
                recorded = side["files"]
                bad = []
                for name, rel in tile_files(arrays, j).items():
                    want = tuple(recorded.get(name, (None,)))
                    if want != states[rel]:
                        what = "missing" if states[rel] == ABSENT else "changed"
                        bad.append(f"{rel} ({'unexpected' if want == ABSENT else what})")
            if not bad:
                trust.listed[(r, j)] = set(side["chunks"]) if side else set()
                continue
            hit = [k for k in touching.get((r, j), []) if flags[k]]
            if hit:
                trust.damaged.extend(bad)
                trust.recompute.update(hit)
            trust.remove.extend(present)
            if why != "missing":
                trust.remove.append(sidecar(r, j))
    for k, (first, end) in enumerate(chunks):
        if not flags[k] or k in trust.recompute:
            continue
        for r in tiles:
            lost = [j for j in _tiles_of(first, end, r) if k not in trust.listed.get((r, j), ())]
            if lost:
                trust.damaged.append(f"{sidecar(r, lost[0])} (no record of chunk {k})")
                trust.recompute.add(k)
                break
    return trust


def record(store: Path, tiles: dict, chunk: int, first: int, count: int, trust, files) -> None:
    """After chunk ``chunk``'s rows are written: rewrite the sidecar of every tile it touched."""
    for r, arrays in tiles.items():
        for j in _tiles_of(first, first + count, r):
            held = sorted(trust.listed.get((r, j), set()) | {chunk})
            states = {name: list(files.state(rel)) for name, rel in tile_files(arrays, j).items()}
            write_record(store / sidecar(r, j), {"chunks": held, "files": states})
            trust.listed[(r, j)] = set(held)
