"""Importer for the Kolakowski 2018 DecaRanging logs (UWB CIRs in a furnished flat).

Source: M. Kolakowski, "UWB Channel Impulse Responses Registered in a Furnished
Apartment", Zenodo, doi:10.5281/zenodo.4742391 (CC BY 4.0); see the dataset's
CARD.md.  Layout read here (the shared one)::

    ROOT/results/N.log                      DecaRanging v3.05 log of geometry N
    ROOT/results/pairs.csv                  file_number,anchor_location,tag_location
    ROOT/results/anchors.csv, tags.csv      location,x,y (metres, 2-D)
    ROOT/results/labels.csv                 file_id,label (LOS | NLOS | NDP NLOS)

One output row per ``Anchor ToF`` line (one two-way-ranging exchange).

Pairing rule (CIR frame <-> range)
----------------------------------
The log is written by the tag.  One exchange reads, in file order::

    21 SS Rx time = ...        anchor's response frame (function code 0x21, sequence SS)
    RX OK ... + Accum Len 1016 + 1016 "re, im" lines
    TX Frame TimeStamp ...     tag's final frame
    29 TT Rx time = ...        anchor's ToF report frame (function code 0x29)
    RX OK ... + Accum Len 1016 + 1016 lines
    Anchor ToF: ... DistRaw ...  the range computed from poll / response / final
    Ra1 ... Db1 ... ns / Rb1 ... Da1 ... ns   the exchange's round / reply times

Exchanges are delimited by ``Anchor ToF`` lines.  A range gets the CIR of the
last ``RX OK`` frame with function code 0x21 (the response) received after the
previous ``Anchor ToF`` line: that is the frame whose reception timestamp
enters the TWR computation, so its channel is the channel of the range
(``cir_frame="report"`` takes the 0x29 report frame of the exchange instead).
Everything not used is counted in ``counts["skipped"]``: the other frame of
the exchange (``report_frame_cir`` / ``response_frame_cir``), an earlier
response superseded by a retry (``superseded_response_cir``), ``RX E`` error
frames with an accumulator dump (``rx_error_frame_cir``), frames with another
function code (``other_frame_cir``), CIRs after the last range
(``trailing_frame_cir``) and lines of unknown shape (``unrecognised_line``).
A range whose exchange holds no usable frame keeps null CIR columns
(``counts["ranges_without_cir"]``).

Units and columns
-----------------
``measured_distance_m`` = ``DistRaw`` (metres in the log).  ``Dist``,
``DistScal``, ``Bias`` (m), ``ToF`` (ns), ``ClockOffset`` (ppm) and ``Ra1``,
``Db1``, ``Rb1``, ``Da1`` (ns) go to ``diag`` under their DecaRanging names;
so do ``RXPACC`` (from ``PSC``, decimal), ``NTH`` (hex), ``SLP``, ``DCR``,
``DCI``, ``RSMPL`` (hex) of the CIR frame and ``Chan``, ``PRF``, ``Plength`` of
the file's mode line (channel 2, PRF 64: the dw1000 profile's CIR buffer and
tap period still apply).  ``fp_index`` = ``HLP`` (accumulator samples),
``rx_power_dbm`` / ``fp_power_dbm`` = ``RSL`` / ``FSL`` (a ``-1.#INF`` level is
null).  ``cir_re`` / ``cir_im`` are the raw accumulator integers as float32.
No heights are published: ``anchor_z_m`` / ``tag_z_m`` are null and
``true_distance_m`` is the 2-D anchor-tag distance.  ``time_s`` is the
frame's DW1000 ``Rx time`` unwrapped over the 40-bit counter period and
relative to the file's first ``Rx time``; ``epoch`` numbers the exchanges of a
file (the tag is static within a file).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from ...errors import DataValidationError, InvalidValueError
from ...paths import data_root
from .result import ImportResult

__all__ = ["DATASET", "ImportResult", "read_kolakowski2018"]

DATASET = "kolakowski2018"
DEVICE = "dw1000"
#: one accumulator sample = 1 / (2 * 499.2 MHz) (CARD.md)
CIR_PERIOD_NS = 1.0016025641
#: the DW1000 system time is a 40-bit counter at 128 * 499.2 MHz (DW1000 user manual)
RX_TIME_WRAP_S = 2.0**40 / (128 * 499.2e6)
RESPONSE_CODE = "21"
REPORT_CODE = "29"
_LABELS = {"LOS": "los", "NLOS": "nlos", "NDP NLOS": "ndp"}

_RX_TIME = re.compile(r"^([0-9A-Fa-f]{2}) ([0-9A-Fa-f]{2}) Rx time = (\S+)")
_FIELD = re.compile(r"(\w+)\(([^)]*)\)")
_ACCUM = re.compile(r"^Accum Len (\d+)\s*$")
_TOF = re.compile(
    r"^Anchor ToF: (\S+) ns Dist: (\S+) m DistRaw: (\S+) m DistScal: (\S+) m "
    r"Bias: (\S+) m ClockOffset: (\S+) ppm\s*$"
)
_TOF_KEYS = ("ToF", "Dist", "DistRaw", "DistScal", "Bias", "ClockOffset")
_ROUNDS = re.compile(r"^(Ra1|Rb1)\s+(\S+)\s+(Db1|Da1)\s+(\S+)\s+ns\s*$")
_MODE = re.compile(r"(Chan|PRF|Plength)\s+(\d+)")
_CIR_LINE = re.compile(r"^\s*-?\d+\s*,\s*-?\d+\s*$")
_INF_LEVEL = re.compile(r"^-?\d*\.?#IN[FD]")
# lines that carry nothing the contract stores (timestamps of our own TX, raw payloads ...)
_IGNORED = (
    "File:",
    "Mode:",
    "txdly",
    "RX DATA:",
    "TX Frame",
    "Adding Antenna Delay",
    "Ra ",
    "Rb ",
)
_IGNORED_RE = re.compile(r"^([0-9A-Fa-f]{2} ){1,2}(Rx time\(un\)|Tx time) = ")


class _Log:
    """State of one log file while it is parsed."""

    def __init__(self, path: Path, cir_frame: str, counts: dict) -> None:
        self.path = path
        self.cir_frame = cir_frame
        self.counts = counts
        self.mode: dict[str, float] = {}
        self.rows: list[dict] = []
        self.frames: list[dict] = []  # RX OK frames since the last range
        self.pending: tuple[str, str, float] | None = None  # (code, seq, rx_time_s)
        self.t0: float | None = None
        self.t_prev = 0.0
        self.wraps = 0
        self.attach_rounds = False  # whether Ra1/Rb1 lines go to the last row

    def fail(self, line_no: int, message: str) -> DataValidationError:
        return DataValidationError(f"{self.path}, line {line_no}: {message}")

    def skip(self, reason: str, n: int = 1) -> None:
        skipped = self.counts["skipped"]
        skipped[reason] = skipped.get(reason, 0) + n

    def number(self, text: str, line_no: int, name: str, base: int = 10) -> float:
        try:
            return float(int(text, 16)) if base == 16 else float(text)
        except ValueError:
            raise self.fail(line_no, f"field {name} = {text!r} is not a number") from None

    def rx_time(self, raw: float) -> float:
        """Unwrap the 40-bit DW1000 Rx time into seconds since the file's first frame."""
        if self.t0 is None:
            self.t0 = raw
        elif raw < self.t_prev:
            self.wraps += 1
        self.t_prev = raw
        return raw + self.wraps * RX_TIME_WRAP_S - self.t0

    def cir_block(self, lines: list[str], i: int) -> tuple[np.ndarray, int]:
        """Parse the ``Accum Len N`` block starting at 0-based line ``i``.

        Returns the ``(N, 2)`` int array and the index of the line after the block.
        """
        m = _ACCUM.match(lines[i]) if i < len(lines) else None
        if m is None:
            raise self.fail(i + 1, "expected 'Accum Len N' after the frame header")
        n_taps = int(m.group(1))
        block = lines[i + 1 : i + 1 + n_taps]
        try:
            values = np.loadtxt(block, delimiter=",", dtype=np.int64, ndmin=2)
            if values.shape != (n_taps, 2):
                raise InvalidValueError("wrong shape")
        except ValueError:
            for k, text in enumerate(block):  # error path only: find the offending line
                if not _CIR_LINE.match(text):
                    if text.count(",") == 1 and text.strip():
                        raise self.fail(
                            i + 2 + k,
                            f"CIR sample {k} {text.strip()!r} is not two integers 're, im'",
                        ) from None
                    raise self.fail(
                        i + 2 + k,
                        f"truncated CIR block: 'Accum Len {n_taps}' at line {i + 1} announces "
                        f"{n_taps} taps but only {k} follow",
                    ) from None
            raise self.fail(
                i + 1 + len(block) + 1,
                f"truncated CIR block: 'Accum Len {n_taps}' at line {i + 1} announces "
                f"{n_taps} taps but the file ends after {len(block)}",
            ) from None
        self.counts["cir_blocks"] += 1
        return values, i + 1 + n_taps

    def frame_header(self, text: str, line_no: int, cir: np.ndarray) -> None:
        fields = dict(_FIELD.findall(text))
        code, seq, t = self.pending if self.pending else (None, None, None)
        self.pending = None
        levels = {}
        for key, name in (("RSL", "rx_power_dbm"), ("FSL", "fp_power_dbm")):
            value = fields.get(key)
            if value is not None and _INF_LEVEL.match(value):
                self.counts["level_not_finite"] += 1
                levels[name] = np.nan
            else:
                levels[name] = np.nan if value is None else self.number(value, line_no, key)
        diag = {}
        for key, out, base in (
            ("PSC", "RXPACC", 10),
            ("NTH", "NTH", 16),
            ("SLP", "SLP", 10),
            ("DCR", "DCR", 10),
            ("DCI", "DCI", 10),
            ("RSMPL", "RSMPL", 16),
        ):
            if key in fields:
                diag[out] = self.number(fields[key], line_no, key, base)
        if "HLP" not in fields:
            raise self.fail(line_no, "RX OK header has no HLP (first-path index) field")
        self.frames.append(
            {
                "code": code,
                "seq": seq,
                "time_s": t,
                "line": line_no,
                "fp_index": self.number(fields["HLP"], line_no, "HLP"),
                "cir": cir,
                "diag": diag,
                **levels,
            }
        )

    def pick_frame(self) -> dict | None:
        """Apply the pairing rule to the frames of the exchange that just ended."""
        want = RESPONSE_CODE if self.cir_frame == "response" else REPORT_CODE
        chosen = None
        for frame in self.frames:
            if frame["code"] == want:
                if chosen is not None:
                    self.skip(f"superseded_{self.cir_frame}_cir")
                chosen = frame
            elif frame["code"] == RESPONSE_CODE:
                self.skip("response_frame_cir")
            elif frame["code"] == REPORT_CODE:
                self.skip("report_frame_cir")
            else:
                self.skip("other_frame_cir")
        self.frames = []
        return chosen

    def range_line(self, text: str, line_no: int) -> None:
        m = _TOF.match(text)
        if m is None:
            raise self.fail(
                line_no,
                "cannot read the 'Anchor ToF' line; expected 'Anchor ToF: X ns Dist: X m DistRaw: X m "
                "DistScal: X m Bias: X m ClockOffset: X ppm'",
            )
        values = {k: self.number(v, line_no, k) for k, v in zip(_TOF_KEYS, m.groups(), strict=True)}
        if not (np.isfinite(values["DistRaw"]) and values["DistRaw"] > 0):
            # said here, against the log and its line, not later against the output shard (issue 16)
            raise self.fail(line_no, f"DistRaw {values['DistRaw']!r} m is not a positive finite range")
        frame = self.pick_frame()
        self.counts["ranges"] += 1
        time_s = frame["time_s"] if frame is not None else None
        if time_s is None:
            if self.t0 is None:  # the log starts mid-exchange: no frame, no clock to date it
                self.skip("range_before_first_frame")
                self.attach_rounds = False
                return
            time_s = self.t_prev + self.wraps * RX_TIME_WRAP_S - self.t0
        diag = {**self.mode, **{k: v for k, v in values.items() if k != "DistRaw"}}
        row = {"line": line_no, "time_s": time_s, "measured_distance_m": values["DistRaw"]}
        if frame is None:
            self.counts["ranges_without_cir"] += 1
        else:
            diag.update(frame["diag"])
            row.update(
                cir=frame["cir"],
                fp_index=frame["fp_index"],
                rx_power_dbm=frame["rx_power_dbm"],
                fp_power_dbm=frame["fp_power_dbm"],
            )
        row["diag"] = diag
        self.rows.append(row)
        self.attach_rounds = True

    def parse(self) -> list[dict]:
        text = self.path.read_bytes().decode("latin-1").replace("\x00", "")
        lines = text.splitlines()
        self.counts["lines"] += len(lines)
        i = 0
        while i < len(lines):
            line = lines[i]
            line_no = i + 1
            i += 1
            if not line.strip():
                continue
            if line.startswith("RX OK"):
                cir, i = self.cir_block(lines, i)
                self.frame_header(line, line_no, cir)
            elif line.startswith("RX E"):
                _, i = (
                    self.cir_block(lines, i)
                    if _ACCUM.match(lines[i] if i < len(lines) else "")
                    else (None, i)
                )
                self.pending = None
                self.skip("rx_error_frame_cir")
            elif line.startswith("Anchor ToF"):
                self.attach_rounds = False
                self.range_line(line, line_no)
            elif (m := _RX_TIME.match(line)) is not None:
                raw = self.number(m.group(3), line_no, "Rx time")
                self.pending = (m.group(1).upper(), m.group(2).upper(), self.rx_time(raw))
            elif (m := _ROUNDS.match(line)) is not None:
                if self.attach_rounds and not self.frames:  # the exchange just closed
                    for key, value in ((m.group(1), m.group(2)), (m.group(3), m.group(4))):
                        self.rows[-1]["diag"][key] = self.number(value, line_no, key)
            elif line.startswith("Mode:"):
                self.mode = {k: float(v) for k, v in _MODE.findall(line)}
            elif line.lstrip().startswith(_IGNORED) or _IGNORED_RE.match(line):
                continue
            else:
                self.skip("unrecognised_line")
        if self.frames:
            self.skip("trailing_frame_cir", len(self.frames))
            self.frames = []
        return self.rows


def _read_table(path: Path, columns: list[str]) -> pd.DataFrame:
    if not path.is_file():
        raise DataValidationError(f"{path}: file not found; the dataset needs it for ground truth")
    table = pd.read_csv(path, skipinitialspace=True)
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise DataValidationError(
            f"{path}, line 1: missing column(s) {', '.join(missing)}; expected {', '.join(columns)}"
        )
    return table


def _geometry(results: Path) -> tuple[dict, dict, dict, dict]:
    """pairs (file -> (anchor, tag, csv line)), anchors, tags (location -> (x, y)), labels."""
    pairs_t = _read_table(results / "pairs.csv", ["file_number", "anchor_location", "tag_location"])
    pairs = {
        int(r.file_number): (int(r.anchor_location), int(r.tag_location), k + 2)
        for k, r in enumerate(pairs_t.itertuples())
    }
    places = []
    for name in ("anchors.csv", "tags.csv"):
        t = _read_table(results / name, ["location", "x", "y"])
        xy = t[["x", "y"]].apply(pd.to_numeric, errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(xy).all(axis=1))
        if bad.size:
            raise DataValidationError(
                f"{results / name}, line {int(bad[0]) + 2}: location {t['location'].iloc[bad[0]]} has no finite x, y "
                f"({t['x'].iloc[bad[0]]}, {t['y'].iloc[bad[0]]}); {bad.size} row(s) affected"
            )
        places.append({int(r.location): (float(r.x), float(r.y)) for r in t.itertuples()})
    labels_path = results / "labels.csv"
    labels = {}
    if labels_path.is_file():
        t = _read_table(labels_path, ["file_id", "label"])
        for k, r in enumerate(t.itertuples()):
            key = str(r.label).strip()
            if key not in _LABELS:
                raise DataValidationError(
                    f"{labels_path}, line {k + 2}: unknown label {key!r}; expected one of "
                    f"{', '.join(_LABELS)}"
                )
            labels[int(r.file_id)] = _LABELS[key]
    return pairs, places[0], places[1], labels


def _log_files(results: Path) -> list[Path]:
    def key(p: Path) -> tuple[int, str]:
        return (int(p.stem), "") if p.stem.isdigit() else (sys.maxsize, p.stem)

    return sorted(results.glob("*.log"), key=key)


def read_kolakowski2018(
    root: Path | str | None = None, *, progress: bool = False, cir_frame: str = "response"
) -> ImportResult:
    """Read the Kolakowski 2018 DecaRanging logs into data-contract rows.

    Parameters
    ----------
    root : path, optional
        The dataset folder (holding ``results/``) or the ``results`` folder
        itself.  Default: ``<data root>/kolakowski2018``.
    progress : bool, default False
        Print one line per log file to stderr.
    cir_frame : {"response", "report"}, default "response"
        Which frame of an exchange gives the row its CIR (module docstring,
        "Pairing rule").

    Returns
    -------
    ImportResult
        ``frame``: one row per ``Anchor ToF`` line, in file then line order;
        ``cir_re`` / ``cir_im`` are float32 arrays of shape ``(1016,)``.
        ``counts``: rows, CIR blocks, ranges and skipped items by reason.

    Raises
    ------
    DataValidationError
        Malformed input, naming the file and line: a truncated CIR block, a
        non-numeric field, an unreadable range line, a log without a
        ``pairs.csv`` row, a pair whose anchor or tag has no coordinates.
    """
    if cir_frame not in ("response", "report"):
        raise InvalidValueError(f"cir_frame must be 'response' or 'report', got {cir_frame!r}")
    base = Path(root) if root is not None else data_root() / DATASET
    results = base / "results" if (base / "results").is_dir() else base
    if not results.is_dir():
        raise DataValidationError(f"{results}: folder not found; expected the dataset's results/")
    pairs, anchors, tags, labels = _geometry(results)
    counts: dict = {
        "files": 0,
        "lines": 0,
        "cir_blocks": 0,
        "ranges": 0,
        "rows": 0,
        "rows_with_cir": 0,
        "ranges_without_cir": 0,
        "ranges_without_label": 0,
        "level_not_finite": 0,
        "skipped": {},
        # every file of results/ is accounted for (issue 16): read, without ranges, or ignored and why
        "files_without_ranges": [],
        "files_ignored": {},
    }
    logs = _log_files(results)
    known = {"pairs.csv", "anchors.csv", "tags.csv", "labels.csv"}
    for p in sorted(results.iterdir()):
        if p.is_file() and p not in logs and p.name not in known:
            why = "log_extension_case_differs" if p.suffix.lower() == ".log" else "not_a_log_or_geometry_file"
            counts["files_ignored"].setdefault(why, []).append(p.name)
        elif p.is_dir():
            counts["files_ignored"].setdefault("folder", []).append(p.name)
    seen: dict[int, Path] = {}
    for path in logs:
        if path.stem.isdigit() and int(path.stem) in seen:
            raise DataValidationError(
                f"{path}: geometry {int(path.stem)} has a second log ({seen[int(path.stem)].name}); its ranges "
                "would be imported twice. Keep one of the two files"
            )
        if path.stem.isdigit():
            seen[int(path.stem)] = path
    parts = []
    for path in logs:
        if not path.stem.isdigit() or int(path.stem) not in pairs:
            raise DataValidationError(
                f"{path}, line 1: {results / 'pairs.csv'} has no row for file_number {path.stem!r}; "
                "cannot give its ranges a ground truth"
            )
        anchor, tag, pair_line = pairs[int(path.stem)]
        for what, loc, table in (("anchor", anchor, anchors), ("tag", tag, tags)):
            if loc not in table:
                raise DataValidationError(
                    f"{results / 'pairs.csv'}, line {pair_line}: {what} location {loc} of file "
                    f"{path.name} is not in {what}s.csv"
                )
        rows = _Log(path, cir_frame, counts).parse()
        counts["files"] += 1
        if progress:
            print(f"{DATASET}: {path.name}: {len(rows)} ranges", file=sys.stderr)
        if not rows:
            counts["files_without_ranges"].append(path.name)
            continue
        parts.append(
            _rows_frame(
                rows, path.stem, anchors[anchor], tags[tag], anchor, tag, labels.get(int(path.stem))
            )
        )
        if int(path.stem) not in labels:
            counts["ranges_without_label"] += len(rows)
    frame = (
        pd.concat(parts, ignore_index=True)
        if parts
        else _rows_frame([], "", (0, 0), (0, 0), 0, 0, None)
    )
    counts["rows"] = len(frame)
    counts["rows_with_cir"] = int(frame["cir_re"].notna().sum())
    if counts["files_ignored"] and progress:
        print(f"{DATASET}: ignored files {counts['files_ignored']}", file=sys.stderr)
    return ImportResult(frame=frame, counts=counts)


def _rows_frame(
    rows: list[dict],
    session: str,
    anchor_xy: tuple[float, float],
    tag_xy: tuple[float, float],
    anchor: int,
    tag: int,
    condition: str | None,
) -> pd.DataFrame:
    n = len(rows)
    cir = [r.get("cir") for r in rows]
    true_distance = float(np.hypot(anchor_xy[0] - tag_xy[0], anchor_xy[1] - tag_xy[1]))
    has_cir = np.array([c is not None for c in cir], dtype=bool)

    def col(name: str) -> np.ndarray:
        return np.array([r.get(name, np.nan) for r in rows], dtype=np.float64)

    return pd.DataFrame(
        {
            "dataset": DATASET,
            "session": [session] * n,
            "epoch": np.arange(n, dtype=np.int64),
            "time_s": col("time_s"),
            "device": DEVICE,
            "anchor_id": f"A{anchor}",
            "anchor_x_m": np.full(n, anchor_xy[0]),
            "anchor_y_m": np.full(n, anchor_xy[1]),
            "anchor_z_m": np.full(n, np.nan),
            "measured_distance_m": col("measured_distance_m"),
            "tag_id": f"T{tag}",
            "tag_x_m": np.full(n, tag_xy[0]),
            "tag_y_m": np.full(n, tag_xy[1]),
            "tag_z_m": np.full(n, np.nan),
            "true_distance_m": np.full(n, true_distance),
            "los": pd.array(
                [None if condition is None else condition == "los"] * n, dtype="boolean"
            ),
            "condition": pd.array([condition] * n, dtype=object),
            "rx_power_dbm": col("rx_power_dbm").astype(np.float32),
            "fp_power_dbm": col("fp_power_dbm").astype(np.float32),
            "cir_re": pd.Series(
                [None if c is None else c[:, 0].astype(np.float32) for c in cir], dtype=object
            ),
            "cir_im": pd.Series(
                [None if c is None else c[:, 1].astype(np.float32) for c in cir], dtype=object
            ),
            "cir_period_ns": np.where(has_cir, CIR_PERIOD_NS, np.nan).astype(np.float32),
            "fp_index": col("fp_index").astype(np.float32),
            "diag": pd.Series([r["diag"] for r in rows], dtype=object),
        }
    )
