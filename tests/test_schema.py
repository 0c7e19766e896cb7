"""Every committed report follows docs/outputs.md (its tables are parsed here)."""

import json
import re
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "outputs.md"
REPORTS = sorted(p.parent for p in (ROOT / "reports").glob("*/manifest.json"))


def tables(text: str) -> dict:
    """{heading: [row dicts]} for every markdown table under a ``##``/``###`` heading."""
    out, heading, header = {}, None, None
    for line in text.splitlines():
        if line.startswith("#"):
            heading, header = line.lstrip("#").strip(), None
        elif line.startswith("|") and heading:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if header is None:
                header = cells
            elif not set("".join(cells)) <= set("-: "):
                out.setdefault(heading, []).append(dict(zip(header, cells)))
        else:
            header = None if not line.startswith("|") else header
    return out


SCHEMA = tables(DOC.read_text())
VERSION = int(re.search(r"\*\*Schema version (\d+)\*\*", DOC.read_text()).group(1))
LABELS = {row["label"]: set(re.findall(r"`([^`<>]+)`", row["values"])) for row in SCHEMA["Labels"]}
OUTPUT_LABELS = LABELS["output"] | {"xy", "yz"}


def allowed(values_cell: str):
    """The label set a column's `values` cell refers to, or None (free text / numbers)."""
    key = values_cell.strip()
    return LABELS.get(key) if key in LABELS else None


NAMED = {"mean_error_mm", "error_mm", "p95_error_mm", "spec_mm", "p95_mm", "mean_mm", "std_mm", "rms_mm", "max_mm",
         "linearisation_rms_mm", "linearisation_max_mm"}


def expand(columns: list, header: list) -> list:
    """Replace placeholders (`<c>_mm`: the task coordinates; `worst_case_<o>_mm, rss_<o>_mm`: per output) by the
    columns the file actually has, in the file's order."""
    out = []
    explicit = {c for c in columns if "<" not in c}
    for c in columns:
        if c == "`<c>_mm`":
            out += [h for h in header if re.fullmatch(r"[a-z]+_(mm|deg)", h) and h not in NAMED]
        elif "<" in c:
            pats = [re.compile(re.escape(p.strip("` ")).replace(re.escape("<o>"), "[a-z]+")
                               .replace("<p>", "[A-Za-z0-9_]+").replace("<id>", "[a-z0-9-]+")) for p in c.split(",")]
            out += [h for h in header if any(p.fullmatch(h) for p in pats) and h not in NAMED and h not in explicit]
        else:
            out.append(c)
    return out


@pytest.mark.parametrize("report", REPORTS, ids=lambda p: p.name)
def test_report_follows_the_schema(report):
    man = json.loads((report / "manifest.json").read_text())
    assert man["schema_version"] == VERSION and man["kinsens_report"] == 1
    for row in SCHEMA["manifest.json"]:
        for key in row["key"].split(","):
            if key.strip() not in ("total_time_s",):
                assert key.strip() in man, key
    csvs = sorted(report.glob("*.csv")) + sorted(report.glob("*.csv.gz"))
    assert csvs
    for path in csvs:
        section = SCHEMA.get(path.name)
        assert section is not None, f"{path.name} is not defined in docs/outputs.md"
        frame = pd.read_csv(path, keep_default_na=False, na_values=[""])
        optional = [r["column"] for r in section if "optional" in r["values"]]
        cols = expand([r["column"] for r in section], list(frame.columns))
        present = [c for c in cols if c not in optional or c in frame.columns]  # optional columns may be absent
        assert list(frame.columns) == present and set(present) >= set(cols) - set(optional), (path.name,
                                                                                            list(frame.columns))
        for r in section:
            col = r["column"]
            if col not in frame.columns:
                continue
            s = frame[col]
            if r["type"] == "float":
                pd.to_numeric(s, errors="raise")
            elif r["type"] == "int":
                assert (pd.to_numeric(s, errors="raise") % 1 == 0).all(), (path.name, col)
            elif r["type"] == "bool":
                assert set(s.astype(str)) <= {"True", "False"}, (path.name, col)
            labels = OUTPUT_LABELS if r["values"] == "output" else allowed(r["values"])
            if r["values"] == "method (ranking)":
                pat = re.compile(r"V?G_\w+|linear|sobol_S1|sobol_ST|sobol_ST_norm|morris|efast_ST|delta")
                bad = [v for v in s.dropna().unique() if not pat.fullmatch(str(v))]
                assert not bad, (path.name, col, bad)
            elif labels is not None:
                bad = set(s.dropna().astype(str)) - labels
                if r["values"] == "direction":
                    bad -= OUTPUT_LABELS
                assert not bad, (path.name, col, bad)
    listed = set(man["files"])
    assert listed == {p.name for p in report.iterdir()} - {"manifest.json"}
