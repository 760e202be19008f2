"""Write ``registry.json``: every file of each catalogued dataset, with its SHA-256 and size.

Run by a maintainer beside a local copy of the datasets::

    python -m uwbml.datasets.build_registry --root ../shared/datasets [--listings tools/dataset_listings]

``--listings`` holds ``NAME.txt`` files: the publisher's file list (one path per line, read off
the public repository), whose files our copy lacks are written without a hash.

Files of the local copy are hashed; the files the publishers list that the copy lacks
(:data:`KNOWN_ELSEWHERE`) are written with ``sha256: null`` (pooch records their hash on first
download and says so).  Files of the copy that are not in the public repository
(:data:`NOT_PUBLISHED`: our dataset cards, licence files that came from a Zenodo record) are
left out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..io.parquet import sha256_file
from .catalogue import CATALOGUE

__all__ = ["NOT_PUBLISHED", "build", "main"]

#: files present in the public repositories but (partly) not in our copy
KNOWN_ELSEWHERE: dict[str, list[str]] = {
    # pairs.csv / labels.csv list geometries 1-57
    "kolakowski2018": [f"results/{i}.log" for i in range(1, 58)] + ["README.md", "loadCIR.py"],
    "ewine": [f"dataset/uwb_dataset_part{i}.csv" for i in range(1, 8)] + ["README.md", "LICENSE.txt"],
    "ghent_idlab": ["features_IIoT_19.csv", "features_IIoT_20.csv", "features_university_hw_processed.csv",
                    "features_university_1_hw_processed.csv", "features_university_esl_processed.csv",
                    "meta_IIoT_19.csv", "meta_IIoT_20.csv", "meta_University.csv"],
    "cliansang": ["uwb_raw_test_dataset_diff_scen/uwbTestDataSetDiffScenarios_balanced.txt",
                  "uwb_raw_test_dataset_diff_scen/uwbTestDataSetDiffScenarios_imbalanced.txt",
                  "uwb_raw_test_dataset_diff_scen/ReadMe.txt", "ReadMe.md"],
}
#: files of our copy that the public repository does not hold
NOT_PUBLISHED = {"CARD.md", "kolakowski2018/LICENCE.md", "hanyang2025/LICENSE"}


def build(root: Path, listings: Path | None = None) -> dict:
    out: dict = {}
    for name in CATALOGUE:
        files: dict[str, dict] = {}
        listed = []
        if listings is not None and (listings / f"{name}.txt").is_file():
            listed = [ln.strip() for ln in (listings / f"{name}.txt").read_text().splitlines()
                      if ln.strip() and not ln.startswith("#")]
        base = root / name
        if base.is_dir():
            for p in sorted(base.rglob("*")):
                rel = p.relative_to(base).as_posix()
                if not p.is_file() or p.name in NOT_PUBLISHED or f"{name}/{rel}" in NOT_PUBLISHED:
                    continue
                files[rel] = {"sha256": sha256_file(p), "size": p.stat().st_size}
        if listed:
            extra = sorted(set(files) - set(listed))
            if extra:  # in our copy (another release of the record) but not in the repository
                print(f"{name}: {len(extra)} files of the copy are not in the publisher's listing, e.g. "
                      f"{extra[:3]}; marked not_in_repository", file=sys.stderr)
                for rel in extra:
                    files[rel]["not_in_repository"] = True
        for rel in [*KNOWN_ELSEWHERE.get(name, []), *listed]:
            files.setdefault(rel, {"sha256": None, "size": None})
        out[name] = {"files": dict(sorted(files.items()))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="folder holding one sub-folder per dataset")
    ap.add_argument("--out", default=str(Path(__file__).with_name("registry.json")))
    default_listings = Path(__file__).resolve().parents[2] / "tools" / "dataset_listings"
    ap.add_argument("--listings", default=str(default_listings) if default_listings.is_dir() else None)
    a = ap.parse_args(argv)
    reg = build(Path(a.root), Path(a.listings) if a.listings else None)
    Path(a.out).write_text(json.dumps(reg, indent=1, sort_keys=True) + "\n")
    for k, v in reg.items():
        n = len(v["files"])
        h = sum(1 for f in v["files"].values() if f["sha256"])
        print(f"{k}: {n} files, {h} with a hash", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
