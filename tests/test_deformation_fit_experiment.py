"""experiments/deformation_fit_ablation.py: its variant names and its table (the fit itself is
tested in tests/correspondence/test_deformation_fit.py)."""

import pytest

from experiments.deformation_fit_ablation import markdown, parse_variant


def test_variants_parse_into_their_parameters():
    assert parse_variant("none") == ("none", ())
    assert parse_variant("oracle20") == ("oracle", (20,))
    assert parse_variant("20:1:0.3") == ("fit", (20, 1.0, 0.3, "point"))
    assert parse_variant("plane:20:1:0.03") == ("fit", (20, 1.0, 0.03, "plane"))
    assert parse_variant("point:10:0:0") == ("fit", (10, 0.0, 0.0, "point"))
    for bad in ("20:1", "edge:20:1:0.3"):
        with pytest.raises(SystemExit, match="m:w:mu"):
            parse_variant(bad)


def test_the_table_has_a_row_per_variant_and_a_cell_per_structure():
    rows = [{"structure": S, "variant": v, "mean": m, "p90": 2 * m, "iters": 3.0, "s": 0.05}
            for S, m0 in (("FC", 1.0), ("TCM", 2.0)) for v, m in (("none", m0), ("20:1:0.3", m0 / 2))]
    text = markdown(rows, ["FC", "TCM"], ["none", "20:1:0.3"]).splitlines()
    assert text[0] == "| variant ([term:]m:w:mu) | FC | TCM | iterations | s / pair |"
    assert text[2] == "| none | 1.00 / 2.00 | 2.00 / 4.00 | 3.0 | 0.050 |"
    assert text[3] == "| 20:1:0.3 | 0.50 / 1.00 | 1.00 / 2.00 | 3.0 | 0.050 |"
