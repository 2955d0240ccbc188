"""The target-fidelity and mixture benchmarks, run whole and held to their targets."""

from __future__ import annotations

import pytest

from benchmarks import data_mixture, target_fidelity


@pytest.mark.slow
def test_target_fidelity_meets_its_targets():
    result = target_fidelity.main([])
    assert result["normal_err_deg_zoom_1_5"] <= 1.0
    assert result["normal_err_deg_build_upsample"] <= 1.0
    assert result["depth_rel_err_zoom_1_5"] <= 1e-4
    assert result["flying_pixels"] == 0 and result["leaked_invalid_pixels"] == 0


@pytest.mark.slow
def test_data_mixture_realises_the_configured_shares():
    assert data_mixture.main([])["max_share_rel_error"] <= 0.1
