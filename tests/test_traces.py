import numpy as np

from jisph import traces
from jisph.reference import load_lobovsky


def test_first_impact_of_a_triangle_pulse():
    t = np.linspace(0, 4, 40001)
    p = np.clip(1.0 - np.abs(t - 2.0) / 0.5, 0, None) * 2.0  # rises from t = 1.5, peak 2 at t = 2
    ta, pk, imp = traces.first_impact(t, p, 0.4, 1.0)
    assert abs(ta - 1.6) < 1e-3 and abs(pk - 2.0) < 1e-3
    exact = 1.0 - 0.5 * 0.1 * 0.4  # pulse area 1 minus the part below the threshold crossing
    assert abs(imp - exact) < 1e-3
    assert np.isnan(traces.arrival(t, p, 5.0))


def test_smoothing_and_band_fraction():
    t = np.linspace(0, 1, 1001)
    p = np.sin(2 * np.pi * 50 * t)  # averages out over a 0.02 window
    assert np.max(np.abs(traces.smooth(t, p, 0.02)[50:-50])) < 0.05
    lo, hi = np.zeros_like(t), np.ones_like(t)
    assert traces.band_fraction(t, np.full_like(t, 0.5), t, lo, hi, (0, 1)) == 1.0
    assert abs(traces.band_fraction(t, t * 2.0, t, lo, hi, (0, 1)) - 0.5) < 0.01


def test_lobovsky_data_match_the_documented_facts(shared_data):
    d = load_lobovsky(shared_data)
    s2 = d["sensor2"]
    sel = (s2["t"] > 2.4) & (s2["t"] < 2.9)
    k = np.argmax(s2["p"][sel])
    assert abs(s2["p"][sel][k] - 1.95) < 0.01 and abs(s2["t"][sel][k] - 2.64) < 0.01
    b = d["sensor2_band"]
    sel = (b["t"] > 2.4) & (b["t"] < 2.9)
    assert abs(b["median"][sel].max() - 1.87) < 0.01
    assert np.all(b["lo"] <= b["hi"])
