"""The signal-dependent CIR noise floor (``link.cir_dynamic_range_db``), traced from the
Kolakowski 2018 CIRs: their peak-to-noise ratio sits near 40 dB whatever the received level."""

from __future__ import annotations

import numpy as np
import pytest

from uwbml.devices import get_device
from uwbml.sim.links import LinkBatch
from uwbml.sim.simulator import simulate_links


def _with_floor(dev_id: str, dr):
    dev = get_device(dev_id)
    return dev.model_copy(update={"link": dev.link.model_copy(update={"cir_dynamic_range_db": dr})})


def _peak_to_noise_db(dev, seed=0, n=150):
    d = np.linspace(2.0, 6.0, n)
    lb = LinkBatch.from_positions(np.tile([0, 0, 1.2], (n, 1)), np.c_[d, np.zeros(n), np.full(n, 1.2)], condition="los")
    tab = simulate_links(lb, dev, rng=seed).table.to_pandas()
    a = np.hypot(np.stack(tab.cir_re.to_numpy()), np.stack(tab.cir_im.to_numpy()))
    pre = np.arange(a.shape[1])[None, :] < tab.fp_index.to_numpy()[:, None] - 20
    noise = np.sqrt(np.nanmedian(np.where(pre, a**2, np.nan), axis=1) / np.log(2))
    return 20 * np.log10(a.max(axis=1) / noise)


def test_floor_pins_the_peak_to_noise_ratio():
    free = np.median(_peak_to_noise_db(get_device("dw1000")))
    pinned = _peak_to_noise_db(_with_floor("dw1000", 30.0))
    # thermal-only LOS at 2-6 m is far above 30 dB, so the floor dominates: the ratio is the
    # configured 30 dB (the noise estimate from ~700 taps has << 0.5 dB spread; the peak tap
    # itself carries the floor's noise too, hence the 1 dB band)
    assert free > 40.0
    assert np.median(pinned) == pytest.approx(30.0, abs=1.0)
    assert np.percentile(pinned, 90) - np.percentile(pinned, 10) < 2.0


def test_floor_default_is_off_and_energy_cirs_refuse_it():
    assert get_device("dw1000").link.cir_dynamic_range_db is None
    lb = LinkBatch.from_positions(np.tile([0, 0, 1.2], (4, 1)), np.c_[np.full(4, 3.0), np.zeros(4), np.full(4, 1.2)])
    with pytest.raises(ValueError, match="coherent CIRs only"):
        simulate_links(lb, _with_floor("3db", 40.0), rng=0)
