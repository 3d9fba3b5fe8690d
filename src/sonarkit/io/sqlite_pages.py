"""The rows of one table read straight from an SQLite file's pages, for a database that SQLite
itself refuses because it is cut short (a log copied or recorded only in part: the b-tree's
inner pages, written where the file stood when they split, may lie past the cut and with them
every row below them).

The layout is SQLite's own (sqlite.org/fileformat2.html): a 100-byte header (page size at byte
16, reserved bytes a page at 20), pages numbered from 1; a table's rows sit in its leaf pages
(flag 0x0D) as cells of ``payload size, rowid, payload`` (varints) with the payload's tail in a
chain of overflow pages (each starting with the next one's number); a payload is a record: a
header of serial types, then the values. Every leaf page the file holds is read, and every cell
on it whose record has the table's column count and the expected kinds of value; a payload whose
overflow chain runs past the file's end, loops, or enters a leaf or an overflow page another
cell's chain took, is incomplete and counted, not returned. Rows come in rowid order, each rowid once.
The pages on the freelist the header names (freed pages, holding deleted rows and old copies of
updated ones) are not read, so an intact database gives sqlite3's rows; where the freelist is lost
(a header damaged, a trunk page past the cut) a freed page may still hold an old copy of a row: the
copy on the lowest-numbered page is kept, which for an append-only log is the live one but need not
be in general. Cells whose bytes overlap a cell kept before them on the page (never on a real page)
are left out.

Nothing is allocated from a size the file states before it is checked against the file's size;
each overflow page serves one row at most, and the cells kept (48 bytes each in memory, a payload
read only when its row is taken) occupy at most twice the file's size in it, so the work and the
memory grow with the file.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Optional, Sequence

import numpy as np

__all__ = ["PageRows", "read_table_pages", "read_columns", "table_columns", "cut_short", "guess_page_size",
           "schema_from_pages", "header_ok"]

_LEAF = 0x0D


@dataclass
class PageRows:
    """What :func:`read_table_pages` found: ``rows`` as ``(rowid, values)`` in rowid order, the
    number of rows whose payload is incomplete (``incomplete``) and the pages read."""
    rows: list = field(default_factory=list)
    incomplete: int = 0
    pages: int = 0


def _varint(b, i: int, end: int) -> tuple[int, int]:
    """SQLite's varint at ``b[i]``: ``(value, next index)``; raises ValueError past ``end``."""
    v = 0
    for k in range(9):
        if i >= end:
            raise ValueError("varint past the cell")
        c = b[i]
        i += 1
        if k == 8:
            return (v << 8) | c, i
        v = (v << 7) | (c & 0x7F)
        if c < 0x80:
            return v, i
    raise ValueError("varint")  # pragma: no cover (the loop returns)


def _value(kind: int, b: bytes, i: int):
    """The value of serial type ``kind`` at ``b[i]`` and its length."""
    if kind == 0:
        return None, 0
    if kind in (8, 9):
        return kind - 8, 0
    if 1 <= kind <= 6:
        n = (1, 2, 3, 4, 6, 8)[kind - 1]
        if i + n > len(b):
            raise ValueError("record cut short")
        return int.from_bytes(b[i:i + n], "big", signed=True), n
    if kind == 7:
        if i + 8 > len(b):
            raise ValueError("record cut short")
        return struct.unpack_from(">d", b, i)[0], 8
    if kind >= 12:
        n = (kind - 12) // 2
        if i + n > len(b):
            raise ValueError("record cut short")
        v = bytes(b[i:i + n])
        return (v if kind % 2 == 0 else v.decode("utf-8", "replace")), n
    raise ValueError(f"serial type {kind}")


def _record(payload: bytes, n_cols: int) -> Optional[list]:
    """A record's values, or None when it does not hold ``n_cols`` columns."""
    try:
        hsize, i = _varint(payload, 0, len(payload))
        if not 1 <= hsize <= len(payload):
            return None
        kinds = []
        while i < hsize:
            k, i = _varint(payload, i, hsize)
            kinds.append(k)
        if len(kinds) != n_cols:
            return None
        out, j = [], hsize
        for k in kinds:
            v, n = _value(k, payload, j)
            out.append(v)
            j += n
        return out
    except ValueError:
        return None


def read_table_pages(path, n_cols: int, accept: Callable[[list], bool],
                     max_payload: int, page_size: Optional[int] = None, lazy: bool = False) -> PageRows:
    """The rows with ``n_cols`` columns that ``accept(values)`` takes, from every table leaf page
    of the SQLite file ``path`` (see the module docstring). A payload over ``max_payload`` bytes
    is skipped as damaged. An INTEGER PRIMARY KEY column reads as None: its value is the rowid.
    ``page_size``: for a file whose header is damaged (:func:`guess_page_size`; no reserved bytes
    assumed), else the header's. ``lazy``: ``rows`` an iterator that reads each payload as it is
    taken (one payload in memory at a time: a log of gigabytes), else a list; either way the
    overflow chains are walked first, so ``incomplete`` is known before the first row."""
    path = Path(path)
    size = path.stat().st_size
    out = PageRows()
    with path.open("rb") as fh:
        head = fh.read(100)
        if len(head) < 100:
            return out
        if page_size is not None:
            page, reserved = int(page_size), 0
        elif head.startswith(b"SQLite format 3\x00"):
            page = struct.unpack_from(">H", head, 16)[0]
            page = 65536 if page == 1 else page
            reserved = head[20]
        else:
            return out
        if page < 512 or page & (page - 1):
            return out
        usable = page - reserved
        if usable < 480:
            return out
        free = _freelist(fh, size, page, head) if page_size is None else None
        cells, order = _cells(fh, size, page, usable, max_payload, n_cols, out, free)
    rows = _rows(path, page, usable, cells, order, n_cols, accept)
    out.rows = rows if lazy else list(rows)
    return out


def _read_page(fh, page: int, n_pages: int, no: int, n: Optional[int] = None) -> Optional[bytes]:
    """Page ``no`` (its first ``n`` bytes), or None when the file does not hold it."""
    if not 1 <= no <= n_pages:
        return None
    fh.seek((no - 1) * page)
    b = fh.read(n or page)
    return b if len(b) == (n or page) else None


def _cells(fh, size: int, page: int, usable: int, max_payload: int, n_cols: int, out: PageRows,
           free: Optional[bytearray] = None) -> tuple:
    """Pass one: every leaf cell whose overflow chain is whole, as rows ``(rowid, leaf, start,
    local, first overflow page, payload size)`` of an int64 array in leaf order, and the order
    that sorts them by rowid (a rowid met twice: in leaf order), the chains walked by their pages' next-page numbers only; ``out``'s
    ``incomplete`` (a copy of a row whose chain is broken, when no whole copy of it is found) and
    ``pages`` counted. A cell is kept only when its record's header, in the cell's own bytes,
    holds ``n_cols`` columns, and when its bytes overlap no cell kept before it on its page (a
    real page's cells never do). The pages of the freelist (``free``: freed pages, whose cells
    are deleted rows' and old copies'; a byte a page, see :func:`_freelist`) are not read. Each kept cell's bytes in the file (its
    pointer, its own bytes, its overflow pages) count against a budget of the file's size, which
    a real file's cells cannot exceed; the rows are kept as 48 bytes each."""
    from array import array

    n_pages = size // page
    x_max = usable - 35
    m_min = ((usable - 12) * 32 // 255) - 23
    used: set = set()              # overflow pages already taken: each serves one row at most
    kept = 0                       # the kept cells' bytes in the file
    leaves = []
    for no in range(1, n_pages + 1):
        b = _read_page(fh, page, n_pages, no, 101)
        hdr = 100 if no == 1 else 0
        if b is not None and b[hdr] == _LEAF and not (free is not None and free[no]):
            leaves.append(no)
    leaf_set = set(leaves)
    flat = array("q")              # the kept cells' six numbers, one after another
    broken = array("q")            # rowids of copies whose chain is broken
    for no in leaves:
        b = _read_page(fh, page, n_pages, no)
        hdr = 100 if no == 1 else 0
        out.pages += 1
        n_cells = struct.unpack_from(">H", b, hdr + 3)[0]
        ptrs = hdr + 8
        if ptrs + 2 * n_cells > usable:
            continue
        taken = bytearray(usable)                      # the page's bytes kept cells hold
        for c in range(n_cells):
            off = struct.unpack_from(">H", b, ptrs + 2 * c)[0]
            if not ptrs + 2 * n_cells <= off < usable or taken[off]:
                continue
            try:
                p_size, i = _varint(b, off, usable)
                rowid, i = _varint(b, i, usable)
            except ValueError:
                continue
            if rowid >= 1 << 63:
                rowid -= 1 << 64                       # (a rowid is a signed 64-bit integer)
            if p_size > max_payload or p_size > size:
                continue
            if p_size <= x_max:
                local, first = p_size, 0
            else:
                k = m_min + (p_size - m_min) % (usable - 4)
                local = k if k <= x_max else m_min
                if i + local + 4 > usable:
                    continue
                first = struct.unpack_from(">I", b, i + local)[0]
            end = i + local + (4 if p_size > x_max else 0)
            if i + local > usable or taken.find(1, off, end) >= 0 or _columns(b, i, i + local) != n_cols:
                continue
            have, nxt, chain = local, first, set()
            while have < p_size:
                # a chain into a page another cell's chain took, or into a leaf, is damaged
                ov = None if nxt in used or nxt in leaf_set or nxt in chain else _read_page(fh, page, n_pages, nxt, 4)
                if ov is None:
                    break
                chain.add(nxt)
                have += min(usable - 4, p_size - have)
                nxt = struct.unpack_from(">I", ov, 0)[0]
            used.update(chain)                         # (walked once: no other cell walks it again)
            if have < p_size:
                if len(broken) < len(flat) // 6 + 1024:
                    broken.append(rowid)
                else:
                    out.incomplete += 1                # (more broken than whole: not sorted out)
                continue
            cost = 2 + (end - off) + page * len(chain)
            if kept + cost > size:
                out.incomplete += 1
                continue
            kept += cost
            taken[off:end] = b"\x01" * (end - off)
            flat.extend((rowid, no, i, local, first, p_size))
    cells = np.frombuffer(flat, np.int64).reshape(-1, 6) if len(flat) else np.zeros((0, 6), np.int64)
    if len(broken):
        out.incomplete += int((~np.isin(np.frombuffer(broken, np.int64), cells[:, 0])).sum())
    return cells, np.argsort(cells[:, 0], kind="stable")


def _freelist(fh, size: int, page: int, head: bytes) -> bytearray:
    """The pages of the freelist the header names (its first trunk page at byte 32, its page count
    at 36; each trunk page: the next trunk's number, a count, the freed pages' numbers), as far as
    they are readable: a byte a page of the file, 1 on a freed one (pages past the file's end are
    no matter). All 0 when the header names none or the list is damaged (a page number under 2,
    a trunk met twice, more pages than the header says); a trunk past the file's end (the cut)
    ends the list where it is."""
    n_pages = size // page
    free = bytearray(n_pages + 1)
    trunk, total = struct.unpack_from(">II", head, 32)
    seen = set()
    listed = 0
    while trunk and total:
        if trunk < 2 or trunk in seen:
            return bytearray(n_pages + 1)
        if trunk > n_pages:
            return free                              # (the cut: what was read is sure)
        seen.add(trunk)
        b = _read_page(fh, page, n_pages, trunk)
        if b is None:
            return free
        nxt, n = struct.unpack_from(">II", b, 0)
        listed += 1 + n
        if n > page // 4 - 2 or listed > total:
            return bytearray(n_pages + 1)
        leaves = struct.unpack_from(f">{n}I", b, 8)
        if any(x < 2 for x in leaves):               # (page 1 is the schema's)
            return bytearray(n_pages + 1)
        free[trunk] = 1
        for x in leaves:
            if x <= n_pages:
                free[x] = 1
        trunk = nxt
    return free


def _columns(b: bytes, i: int, end: int) -> int:
    """The number of columns in the record header at ``b[i:end]`` (a cell's own bytes), or -1
    when the header does not lie whole there or is damaged."""
    try:
        hsize, j = _varint(b, i, end)
        if hsize < 1 or i + hsize > end:
            return -1
        n = 0
        while j < i + hsize:
            _, j = _varint(b, j, i + hsize)
            n += 1
        return n
    except ValueError:
        return -1


def _rows(path: Path, page: int, usable: int, cells: np.ndarray, order: np.ndarray, n_cols: int,
          accept) -> Iterator[tuple[int, list]]:
    """Pass two: ``(rowid, values)`` of the cells whose record ``accept`` takes, each rowid once
    (its first such cell), each payload read when its row is taken."""
    n_pages = path.stat().st_size // page
    last = None
    leaf, b = None, None                        # (the leaf page last read: cells in a row share it)
    with path.open("rb") as fh:
        for k in order:
            rowid, no, i, local, first, p_size = cells[k].tolist()
            if rowid == last:
                continue
            if no != leaf:
                leaf, b = no, _read_page(fh, page, n_pages, no)
            if b is None:
                continue
            parts = [b[i:i + local]]
            have, nxt = local, first
            while have < p_size:
                ov = _read_page(fh, page, n_pages, nxt)
                if ov is None:
                    break
                take = min(usable - 4, p_size - have)
                parts.append(ov[4:4 + take])
                have += take
                nxt = struct.unpack_from(">I", ov, 0)[0]
            values = _record(b"".join(parts), n_cols) if have == p_size else None
            if values is not None and accept(values):
                last = rowid
                yield rowid, values


_PAGE_SIZES = (4096, 1024, 2048, 8192, 16384, 32768, 65536, 512)


def guess_page_size(path) -> Optional[int]:
    """The page size of an SQLite file whose header is damaged: the size at which page 1 holds a
    table b-tree header at byte 100 and at least 80 % of the next pages (up to 200) start as a
    b-tree page (flag 2, 5, 10 or 13, a cell count that fits) or an overflow page (the number of
    a page of the file); None when no size does."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            if fh.read(101)[100:101] not in (b"\x0d", b"\x05"):
                return None
            for page in _PAGE_SIZES:
                n = size // page
                if n < 3:
                    continue
                ok = tot = 0
                for no in range(2, min(n, 201) + 1):
                    fh.seek((no - 1) * page)
                    b = fh.read(8)
                    tot += 1
                    nxt = int.from_bytes(b[:4], "big")
                    cells = int.from_bytes(b[3:5], "big")
                    # a b-tree page (its cell count fits the page) or an overflow page pointing on
                    # to a page of the file (not 0: a run of zero bytes is no evidence)
                    ok += (b[0] in (2, 5, 10, 13) and 0 < cells < page // 2) or 0 < nxt <= n
                if tot and ok >= 0.8 * tot:
                    return page
    except OSError:
        return None
    return None


def schema_from_pages(path, table: str, page_size: int) -> Optional[list[tuple[str, str, int]]]:
    """:func:`table_columns` for a file whose header is damaged: ``table``'s ``CREATE TABLE``
    statement read from the schema's leaf pages, its columns as SQLite parses it (in memory)."""
    import sqlite3

    got = read_table_pages(path, 5, lambda v: v[0] == "table" and v[1] == table and isinstance(v[4], str),
                           1 << 20, page_size=page_size)
    if not got.rows:
        return None
    sql = got.rows[0][1][4]
    # the statement is the file's: only a plain CREATE TABLE of ``table`` may run (no SELECT, no
    # function, no ATTACH or VACUUM INTO, nothing but the schema's own rows written), bounded in time
    # (one statement: sqlite3 refuses more than one)
    if len(sql) > _MAX_SCHEMA_SQL or not re.match(r"\s*CREATE\s+TABLE\b", sql, re.IGNORECASE):
        return None
    con = sqlite3.connect(":memory:")
    try:
        con.set_authorizer(lambda action, a1, a2, db, trig: _schema_authorizer(table, action, a1, a2, db))
        con.set_progress_handler(lambda: 1, 100_000)         # (non-zero: the statement is stopped)
        con.execute(sql)
        con.set_authorizer(None)
        con.set_progress_handler(None, 0)
        return [(str(r[1]), str(r[2]), int(r[5])) for r in con.execute(f"PRAGMA table_info({table})")] or None
    except (sqlite3.Error, ValueError):
        return None
    finally:
        con.close()


#: the longest CREATE TABLE statement :func:`schema_from_pages` runs
_MAX_SCHEMA_SQL = 1 << 16


def _schema_authorizer(table: str, action: int, a1, a2, db) -> int:
    """SQLite's authorizer for :func:`schema_from_pages`: creating ``table`` in the main database,
    what a plain CREATE TABLE makes beside it (the automatic indexes of its UNIQUE and non-integer
    PRIMARY KEY constraints, ``sqlite_sequence`` for AUTOINCREMENT), the schema rows that writes,
    and nothing else."""
    import sqlite3

    ok = ((action == sqlite3.SQLITE_CREATE_TABLE and a1 in (table, "sqlite_sequence") and db == "main")
          or (action == sqlite3.SQLITE_CREATE_INDEX and a2 == table and str(a1).startswith("sqlite_autoindex_")
              and db == "main")
          or (action in (sqlite3.SQLITE_INSERT, sqlite3.SQLITE_UPDATE, sqlite3.SQLITE_READ)
              and a1 in ("sqlite_master", "sqlite_schema") and db == "main")
          or (action == sqlite3.SQLITE_READ and a1 == table and db == "main"))    # (its CHECK constraints)
    return sqlite3.SQLITE_OK if ok else sqlite3.SQLITE_DENY


def header_ok(head: bytes) -> bool:
    """Whether the first 100 bytes of an SQLite file (its magic string checked elsewhere) hold a
    header SQLite accepts: a page size that is a power of two from 512 to 65536, file format
    versions 1 or 2, room for a page's content past its reserved bytes, and the fixed payload
    fractions 64 / 32 / 32 (sqlite.org/fileformat.html, section 1.3)."""
    if len(head) < 100:
        return False
    page = struct.unpack_from(">H", head, 16)[0]
    page = 65536 if page == 1 else page
    return (page in _PAGE_SIZES and head[18] in (1, 2) and head[19] in (1, 2) and page - head[20] >= 480
            and head[21:24] == b"\x40\x20\x20")


def cut_short(path) -> Optional[str]:
    """The damage to report when an SQLite file is shorter than its header's page size x page
    count (bytes 16 and 28, big-endian), else None."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(100)
            size = path.stat().st_size
    except OSError:
        return None
    if len(head) < 32:
        return f"byte {len(head)} (the database header cut short)"
    page = struct.unpack_from(">H", head, 16)[0]
    page = 65536 if page == 1 else max(page, 512)
    n = struct.unpack_from(">I", head, 28)[0]
    if n and page * n > size:
        return f"byte {size} (the database cut short: {page * n} bytes in its {n} pages)"
    return None


def table_columns(path, table: str) -> Optional[list[tuple[str, str, int]]]:
    """``(name, type, pk)`` of ``table``'s columns from the schema on the database's first page
    (read even when the file is cut short), or None when it cannot be read or has no such table."""
    import sqlite3

    try:
        con = sqlite3.connect(f"{Path(path).resolve().as_uri()}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error:
        return None
    try:
        con.execute("PRAGMA writable_schema=ON")     # (a cut-short file's page count not checked)
        cols = [(str(r[1]), str(r[2]), int(r[5])) for r in con.execute(f"PRAGMA table_info({table})")]
    except (sqlite3.Error, ValueError):
        return None
    finally:
        con.close()
    return cols or None


def column_order(cols: Sequence[tuple[str, str, int]]) -> tuple[list[str], Optional[str]]:
    """The names of ``PRAGMA table_info`` rows ``(name, type, pk)`` in order, and the INTEGER
    PRIMARY KEY column (read as None in a record: the rowid), if any."""
    names = [c[0] for c in cols]
    pk = [c for c in cols if c[2]]
    key = pk[0][0] if len(pk) == 1 and pk[0][1].strip().upper() == "INTEGER" else None
    return names, key


def read_columns(path, cols: Sequence[tuple[str, str, int]], want: Sequence[str], accept: Callable[[list], bool],
                 max_payload: int, page_size: Optional[int] = None) -> Optional[PageRows]:
    """:func:`read_table_pages` (lazily) of a table whose columns are ``cols`` (``PRAGMA
    table_info`` rows ``(name, type, pk)``), its rows as ``(key, [the values of want])``: ``key``
    the INTEGER PRIMARY KEY's value, or the rowid; ``accept`` judges the wanted values. None when
    the table lacks a wanted column."""
    names, key = column_order(cols)
    if not set(want) <= set(names):
        return None
    at = [names.index(n) for n in want]
    k = None if key is None else names.index(key)
    got = read_table_pages(path, len(names), lambda v: accept([v[i] for i in at]), max_payload,
                           page_size=page_size, lazy=True)
    got.rows = ((rid if k is None or v[k] is None else v[k], [v[i] for i in at]) for rid, v in got.rows)
    return got

