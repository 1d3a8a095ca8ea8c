"""Table 3's ordering checks on hand-made marker rows: the paired (McNemar) test."""

from __future__ import annotations

import math

import pytest

from validation.paper_tables import mcnemar_greater, ordering_checks


def test_mcnemar_exact_known_answers():
    # 8 pairs right only in a, 1 only in b, 5 concordant: p = P(X >= 8 | n = 9, 1/2) = 10/512
    a = [1] * 8 + [0] + [1] * 3 + [0] * 2
    b = [0] * 8 + [1] + [1] * 3 + [0] * 2
    assert mcnemar_greater(a, b) == (8, 1, pytest.approx(10 / 512))
    assert mcnemar_greater(b, a)[2] == pytest.approx(1 - 1 / 512)  # P(X >= 1 | n = 9)
    only_a, only_b, p = mcnemar_greater([1, 0], [1, 0])
    assert (only_a, only_b) == (0, 0) and math.isnan(p)
    with pytest.raises(ValueError):
        mcnemar_greater([1], [1, 0])


def _rows(dolp_right, s0_right):
    rows = []
    for img, right in (("dolp", dolp_right), ("s0", s0_right)):
        for k, r in enumerate(right):
            rows.append({"image_type": img, "method": "model", "frames": "10", "radial_position_mm": 50.0,
                         "image_id": 1 + k // 10, "annotation_id": k, "accurate": r, "accepted": r})
    return rows


def test_dolp_vs_s0_is_paired_per_marker():
    # 20 markers: S0 right on 8, DoLP right on those 8 and 4 more. Unpaired (Fisher) the
    # rates 12/20 vs 8/20 give p = 0.17; paired, the 4 discordant markers all favour DoLP:
    # p = 1/16.
    dolp = [True] * 12 + [False] * 8
    s0 = [True] * 8 + [False] * 12
    check = ordering_checks(_rows(dolp, s0), ["model"], 10)[0]
    assert check["holds"] is True and check["discordant"] == [4, 0]
    assert check["p_value"] == pytest.approx(1 / 16)
    # the same rates on other markers (S0 right where DoLP is wrong): 12 vs 8 discordant
    s0_other = [False] * 12 + [True] * 8
    check = ordering_checks(_rows(dolp, s0_other), ["model"], 10)[0]
    assert check["discordant"] == [12, 8]
    assert check["p_value"] == pytest.approx(sum(math.comb(20, k) for k in range(12, 21)) / 2 ** 20)


def test_checks_text_with_no_discordant_pair_and_after_json():
    """No discordant pair: p is NaN (None once written to JSON); the text says "–"."""
    import json

    from validation.paper_tables import checks_text
    from validation.report import jsonable

    rows = _rows([True] * 3 + [False] * 2, [True] * 3 + [False] * 2)
    checks = ordering_checks(rows, ["model"], 10)
    assert math.isnan(checks[0]["p_value"])
    for c in (checks, json.loads(json.dumps(jsonable(checks)))):
        line = checks_text(c)[0]
        assert "only in DoLP / only in S0 0 / 0" in line and "McNemar p = –" in line
