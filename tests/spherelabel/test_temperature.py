"""Temperature scaling: the fit recovers a known over-confidence and lowers the ECE."""

from __future__ import annotations

import numpy as np
import pytest

from spherelabel.temperature import ece_before_after, fit_temperature, softmax


def test_fit_recovers_the_scale_of_over_confident_logits() -> None:
    rng = np.random.default_rng(0)
    z = rng.normal(0, 2.0, (20000, 5))
    p = softmax(z)
    labels = (rng.random((len(z), 1)) > p.cumsum(axis=1)).sum(axis=1)  # drawn from softmax(z)
    t = fit_temperature(3.0 * z, labels)  # three times too confident
    assert t == pytest.approx(3.0, rel=0.1)
    before, after = ece_before_after(3.0 * z, labels, t)
    assert after < 0.02 < before
    assert fit_temperature(z, labels) == pytest.approx(1.0, rel=0.1)


def test_nothing_to_fit_and_bad_shapes() -> None:
    assert fit_temperature(np.zeros((0, 3)), np.zeros(0, int)) == 1.0
    with pytest.raises(ValueError, match="do not match"):
        fit_temperature(np.zeros((4, 3)), np.zeros(3, int))
