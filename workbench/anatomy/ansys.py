"""Readers for the ANSYS-era text files of the GIPSA-lab generic tongue (as shipped with ArtiSynth).

Pure parsers: they return the file's content in its own frame and numbering (1-based ids) and never
convert. :mod:`workbench.anatomy.artisynth` does the conversion to the workbench conventions.

* ``tongue.node``: lines ``id x y z`` (metres).
* ``tongue.elem``: ANSYS EWRITE layout, 14 integers a line: 8 node ids ``I J K L M N O P``,
  5 attributes and the element id.
* ``CreateMuscles.mac``: ``muscleName(k) = 'NAME'`` then, per bundle, ``ESEL,S|A,ELEM,,start[,end[,inc]]``
  lines closed by ``CM,<name>,ELEM``.
* ``Fibers.mac``: ``FIBER(k,f,m)=nodeId`` (k-th node of fibre f of muscle m), ``NB_FIBERS(m)=n``,
  ``NB_NODES_FIBER(f,m)=n``.
* ``*.art`` exciter files: ``targets=[ b/<bundle>/e|f/<k> ... ]`` and ``name="..."``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.errors import FormatError
from workbench.types import FloatArray, IntArray


def _text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read: {exc.strerror}", path) from None
    return raw.decode("latin-1").replace("\r\n", "\n").replace("\r", "\n")


def _strip_comment(line: str) -> str:
    return line.split("!", 1)[0].strip()


def read_nodes(path: Path) -> tuple[IntArray, FloatArray]:
    """Node file -> ``(ids (n,) int, xyz (n, 3) float)`` in file order."""
    rows = []
    for lineno, line in enumerate(_text(path).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 4:
            raise FormatError(f"line {lineno}: expected 'id x y z', got {line.strip()!r}", path)
        try:
            rows.append((float(parts[0]), float(parts[1]), float(parts[2]), float(parts[3])))
        except ValueError:
            raise FormatError(f"line {lineno}: not numbers: {line.strip()!r}", path) from None
    if not rows:
        raise FormatError("no nodes", path)
    a = np.asarray(rows)
    ids = a[:, 0].astype(np.int64)
    if not np.all(np.isfinite(a[:, 1:])):
        raise FormatError("non-finite coordinates", path)
    return ids, a[:, 1:].copy()


def read_hex_elements(path: Path) -> tuple[IntArray, IntArray]:
    """EWRITE element file -> ``(element ids (m,) int, node ids (m, 8) int in I..P order)``."""
    conn, ids = [], []
    for lineno, line in enumerate(_text(path).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 14:
            raise FormatError(f"line {lineno}: expected 14 integers (EWRITE layout), got {len(parts)}", path)
        try:
            vals = [int(p) for p in parts]
        except ValueError:
            raise FormatError(f"line {lineno}: not integers: {line.strip()!r}", path) from None
        conn.append(vals[:8])
        ids.append(vals[13])
    if not conn:
        raise FormatError("no elements", path)
    return np.asarray(ids, dtype=np.int64), np.asarray(conn, dtype=np.int64)


_NAME_RE = re.compile(r"muscleName\((\d+)\)\s*=\s*'([^']+)'", re.IGNORECASE)


def read_muscle_elements(path: Path) -> dict[str, IntArray]:
    """``CreateMuscles.mac`` -> bundle name -> (k,) int of 1-based element ids (in selection order).

    ``ESEL,S`` starts a new selection, ``ESEL,A`` adds; ranges ``start,end[,inc]`` are inclusive;
    ``CM,<name>,ELEM`` stores the selection under the name. Bundles come out in file order.
    """
    out: dict[str, IntArray] = {}
    selection: list[int] = []
    for lineno, raw in enumerate(_text(path).splitlines(), 1):
        line = _strip_comment(raw)
        if not line:
            continue
        fields = [f.strip() for f in line.split(",")]
        head = fields[0].upper()
        if head == "ESEL":
            if len(fields) < 5 or fields[2].upper() != "ELEM":
                continue
            try:
                nums = [int(f) for f in fields[4:] if f]
            except ValueError:
                raise FormatError(f"line {lineno}: bad ESEL range {line!r}", path) from None
            if not nums:
                continue
            start = nums[0]
            end = nums[1] if len(nums) > 1 else start
            inc = nums[2] if len(nums) > 2 else 1
            if inc <= 0 or end < start:
                raise FormatError(f"line {lineno}: bad ESEL range {line!r}", path)
            ids = list(range(start, end + 1, inc))
            mode = fields[1].upper()
            if mode == "S":
                selection = ids
            elif mode == "A":
                selection.extend(i for i in ids if i not in selection)
            else:
                raise FormatError(f"line {lineno}: unsupported ESEL mode {fields[1]!r}", path)
        elif head == "CM" and len(fields) >= 3 and fields[2].upper() == "ELEM":
            name = fields[1]
            if name.upper() == "NEW_TISSUE":
                continue
            out[name] = np.asarray(selection, dtype=np.int64)
    if not out:
        raise FormatError("no 'CM,<name>,ELEM' bundle definitions found", path)
    return out


def read_muscle_names(path: Path) -> list[str]:
    """The ``muscleName(k) = '...'`` list of a macro file, in index order."""
    found = {int(m.group(1)): m.group(2) for m in _NAME_RE.finditer(_text(path))}
    if not found:
        raise FormatError("no muscleName(k) = '...' entries", path)
    return [found[k] for k in sorted(found)]


_FIBER_RE = re.compile(r"^\s*FIBER\((\d+),(\d+),(\d+)\)\s*=\s*(\d+)", re.IGNORECASE | re.MULTILINE)
_NBF_RE = re.compile(r"^\s*NB_FIBERS\((\d+)\)\s*=\s*(\d+)", re.IGNORECASE | re.MULTILINE)
_NBN_RE = re.compile(r"^\s*NB_NODES_FIBER\((\d+),(\d+)\)\s*=\s*(\d+)", re.IGNORECASE | re.MULTILINE)


def read_fibres(path: Path) -> list[list[IntArray]]:
    """``Fibers.mac`` -> per muscle (1..M in file numbering, returned 0-based as list index) the fibres,
    each a (k,) int array of 1-based node ids in polyline order.

    The counts ``NB_FIBERS`` and ``NB_NODES_FIBER`` are checked against the ``FIBER`` entries.
    """
    text = _text(path)
    n_fibres: dict[int, int] = {}
    for m in _NBF_RE.finditer(text):
        n_fibres[int(m.group(1))] = int(m.group(2))
    n_nodes: dict[tuple[int, int], int] = {}
    for m in _NBN_RE.finditer(text):
        n_nodes[(int(m.group(1)), int(m.group(2)))] = int(m.group(3))
    entries: dict[tuple[int, int], dict[int, int]] = {}
    for m in _FIBER_RE.finditer(text):
        k, f, mu, node = (int(g) for g in m.groups())
        entries.setdefault((mu, f), {})[k] = node
    if not n_fibres:
        raise FormatError("no NB_FIBERS(m) entries", path)
    out: list[list[IntArray]] = []
    for mu in range(1, max(n_fibres) + 1):
        fibres = []
        for f in range(1, n_fibres.get(mu, 0) + 1):
            nodes = entries.get((mu, f))
            expected = n_nodes.get((f, mu))
            if not nodes or expected is None:
                raise FormatError(f"fibre {f} of muscle {mu} is missing", path)
            if sorted(nodes) != list(range(1, expected + 1)):
                raise FormatError(
                    f"fibre {f} of muscle {mu}: NB_NODES_FIBER = {expected} but nodes {sorted(nodes)} are given", path
                )
            fibres.append(np.asarray([nodes[k] for k in range(1, expected + 1)], dtype=np.int64))
        out.append(fibres)
    return out


@dataclass(frozen=True)
class ArtTarget:
    """One ``b/<bundle>[/e|f/<k>]`` target of an ArtiSynth exciter (indices 0-based)."""

    bundle: int
    kind: str | None  # "e" (element descriptor), "f" (fibre segment) or None (whole bundle)
    index: int | None


@dataclass(frozen=True)
class ArtExciter:
    name: str
    targets: tuple[ArtTarget, ...]


_TARGET_RE = re.compile(r"^b/(\d+)(?:/([ef])/(\d+))?$")


def read_exciters(path: Path) -> list[ArtExciter]:
    """An ArtiSynth ``MuscleExciter`` file or a ``ComponentList`` of them -> exciters in file order."""
    text = _text(path)
    out: list[ArtExciter] = []
    tokens = _tokens(text)
    targets: list[ArtTarget] = []
    in_targets = False
    for tok in tokens:
        if tok == "targets=[":
            in_targets, targets = True, []
        elif in_targets and tok == "]":
            in_targets = False
        elif in_targets:
            m = _TARGET_RE.match(tok)
            if not m:
                raise FormatError(f"unknown exciter target {tok!r}", path)
            kind = m.group(2)
            out_t = ArtTarget(int(m.group(1)), kind, int(m.group(3)) if kind else None)
            targets.append(out_t)
        elif tok.startswith("name="):
            name = tok[5:].strip('"')
            if name != "exciters":
                out.append(ArtExciter(name, tuple(targets)))
            targets = []
    return out


def _tokens(text: str) -> Iterator[str]:
    for line in text.splitlines():
        s = line.strip()
        if not s:
            continue
        if s.startswith("[ targets=["):
            yield "targets=["
        elif s == "targets=[":
            yield "targets=["
        elif s.startswith("["):
            rest = s[1:].strip()
            if rest:
                yield from _tokens(rest)
        elif s == "]":
            yield "]"
        else:
            yield s


def read_index_list(path: Path) -> IntArray:
    """Whitespace-separated integers (e.g. attachment node indices) -> (k,) int."""
    try:
        return np.asarray([int(t) for t in _text(path).split()], dtype=np.int64)
    except ValueError:
        raise FormatError("expected whitespace-separated integers", path) from None
