#!/usr/bin/env python3
"""The epicycle method in plain numpy, for the speed comparison of `benches/compare-numpy`.

Per record: mean removal, periodic Hann window, numpy rfft, amplitude spectrum; the noise floor
of each harmonic region (the `floor_quantile` of |V|^2); the carrier speed refined from the
reference lines; then every comb line's kurtosis band search and floor gate, and eq 6's ALR of
ring, sun and planet against the median of the baseline records' lines. The lines, regions and
limits come from the plan epicycle builds for the same baseline (`epicycle bench --dump-plan`),
so both programs compute the same thing. Left out (epicycle does them too, so the comparison
favours numpy): the line-smear check and order tracking, the envelope witness, the harmonic
choice and the plan itself, and the report's evidence and location rules.

Usage: numpy_reference.py PLAN.json BASELINE.h5 TEST.h5 [--output ALR.json]
"""

import argparse
import json
import math
import sys

import h5py
import numpy as np

HANN_ENBW = 1.5


def quantile(values, q):
    """epicycle's `spectrum::quantile`: the element of rank round((n-1)q)."""
    if len(values) == 0:
        return 0.0
    k = int(math.floor((len(values) - 1) * q + 0.5))
    return float(np.partition(values, k)[k])


class Analyzer:
    def __init__(self, n, fs):
        self.n = n
        self.df = fs / n
        k = np.arange(n)
        self.window = 0.5 - 0.5 * np.cos(2.0 * np.pi * k / n)
        self.scale = 2.0 / self.window.sum()

    def spectrum(self, x, max_bin):
        out = np.fft.rfft((x - x.mean()) * self.window)
        top = min(max_bin, len(out) - 1)
        return np.abs(out[: top + 1]) * self.scale


def magnitude_at(mag, bins):
    i = np.floor(bins).astype(np.int64)
    ok = (bins >= 0) & (i + 1 < len(mag))
    i = np.where(ok, i, 0)
    t = bins - i
    return np.where(ok, mag[i] * (1.0 - t) + mag[i + 1] * t, 0.0)


def peak_near(mag, b, reach):
    centre = int(math.floor(b + 0.5))
    lo = max(centre - reach, 1)
    hi = min(centre + reach, len(mag) - 2)
    if lo > hi:
        return None
    k = lo + int(np.argmax(mag[lo : hi + 1]))
    a, m, c = (math.log(max(v, 1e-300)) for v in mag[k - 1 : k + 2])
    denom = a - 2.0 * m + c
    delta = min(max(0.5 * (a - c) / denom, -0.5), 0.5) if denom < 0.0 else 0.0
    return k + delta, float(mag[k])


def refine_carrier_hz(mag, df, reference, fc, tol, floor):
    top = max(o for o, _ in reference)
    step = 0.5 * df / (top * fc)
    n_steps = math.ceil(tol / step)
    strongest = sorted(reference, key=lambda r: -r[1])[:3]
    s = 1.0 + np.arange(-n_steps, n_steps + 1) * step
    score = sum(w * magnitude_at(mag, o * fc * s / df) for o, w in strongest)
    best = s[int(np.argmax(score))]
    sum_w = sum_fc = 0.0
    for o, w in reference:
        p = peak_near(mag, o * fc * best / df, 2)
        if p is not None and p[1] > 10.0 * floor:
            sum_w += w * p[1]
            sum_fc += w * p[1] * p[0] * df / o
    return sum_fc / sum_w if sum_w > 0.0 else None


def measure_line(mag, centre, hmin, hmax, floor_power, comb):
    """Kurtosis watershed and floor gate of one band (epicycle's `comb::measure_line`)."""
    hmax = min(hmax, centre, len(mag) - 1 - centre)
    hmin = min(hmin, hmax)
    x = mag[centre - hmax : centre + hmax + 1] - mag[centre]
    # Sums over [c-h, c+h] for every h: the centre plus the cumulative pairs.
    pairs = x[hmax + 1 :], x[:hmax][::-1]
    moments = []
    for p in (1, 2, 3, 4):
        moments.append(np.concatenate(([0.0], np.cumsum(pairs[0] ** p + pairs[1] ** p))) + x[hmax] ** p)
    s1, s2, s3, s4 = (m[hmin:] for m in moments)
    v = mag[centre - hmax : centre + hmax + 1] ** 2
    power = (np.concatenate(([0.0], np.cumsum(v[hmax + 1 :] + v[:hmax][::-1]))) + v[hmax])[hmin:]
    n = 2.0 * np.arange(hmin, hmax + 1) + 1.0
    mu = s1 / n
    m2 = s2 / n - mu * mu
    m4 = s4 / n - 4.0 * mu * s3 / n + 6.0 * mu * mu * s2 / n - 3.0 * mu**4
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(m2 <= 1e-300, 1.0, m4 / (m2 * m2))
    # Grow while the kurtosis has not risen `kurtosis_rise` above the lowest value so far.
    low = np.minimum.accumulate(k)
    rose = np.nonzero(k[1:] > low[:-1] * (1.0 + comb["kurtosis_rise"]))[0]
    stop = rose[0] + 1 if len(rose) else len(k)
    best = int(np.argmin(k[:stop]))
    h = hmin + best
    noise = (2 * h + 1) * floor_power
    limit = math.sqrt((comb["floor_gate"] - 1.0) * noise / HANN_ENBW)
    pw = power[best]
    magnitude = math.sqrt((pw - noise) / HANN_ENBW) if pw > comb["floor_gate"] * noise else 0.0
    return magnitude, limit


def prepare(plan, analyzer, x, input_rpm):
    """The line measures of one record: (magnitude, limit) per plan line."""
    df = analyzer.df
    fc_in = input_rpm / 60.0
    tol = plan["tolerance"]
    margin = tol + plan["max_variation"]
    max_bin = math.ceil(plan["max_order"] * fc_in * (1.0 + margin) / df) + 2
    mag = analyzer.spectrum(x, max_bin)
    comb = plan["comb"]
    q = comb["floor_quantile"]
    floors = []
    for r in plan["regions"]:
        lo = min(int(r["lo_order"] * fc_in / df), len(mag) - 1)
        hi = min(math.ceil(r["hi_order"] * fc_in / df), len(mag))
        stride = max((hi - lo) // 16384, 1)
        power = mag[lo:hi:stride] ** 2
        floors.append(quantile(power, q) / -math.log(1.0 - q))
    floor_amplitude = math.sqrt(min(floors))
    fc = refine_carrier_hz(mag, df, plan["reference_lines"], fc_in, tol, floor_amplitude)
    if fc is None:
        raise ValueError("no mesh line stands out")
    hmin = comb["min_half_width_bins"]
    last = len(mag) - 1
    out = []
    for line in plan["lines"]:
        centre = min(max(int(math.floor(line["order"] * fc / df + 0.5)), hmin), last - hmin)
        hmax = max(int(math.floor(line["max_half_width_orders"] * fc / df)), hmin)
        out.append(measure_line(mag, centre, hmin, hmax, floors[line["region"]], comb))
    return np.array(out)


def alr(record, baseline):
    a_mag, a_lim = record[:, 0], record[:, 1]
    b_mag, b_lim = baseline[:, 0], baseline[:, 1]
    a_on, b_on = a_mag > 0.0, b_mag > 0.0
    lim = np.maximum(a_lim, b_lim)
    with np.errstate(divide="ignore", invalid="ignore"):
        both = np.abs(np.log(a_mag / b_mag))
        only_a = np.maximum(np.log(a_mag / lim), 0.0)
        only_b = np.maximum(np.log(b_mag / lim), 0.0)
    terms = np.where(a_on & b_on, both, np.where(a_on, only_a, only_b))
    used = a_on | b_on
    n = int(used.sum())
    return (float(terms[used].sum() / n) if n else 0.0), n


def records(path):
    with h5py.File(path, "r") as f:
        signal = f["/records/signal"]
        rpm = f["/records/input_rpm"][:]
        fs = float(signal.attrs["sample_rate_hz"])
        for i in range(signal.shape[0]):
            yield fs, signal[i].astype(np.float64), float(rpm[i])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("plan")
    p.add_argument("baseline")
    p.add_argument("test")
    p.add_argument("--output", help="write each record's ALR (ring, sun, planet) as JSON")
    args = p.parse_args()
    with open(args.plan) as f:
        plan = json.load(f)
    analyzer = None

    def measures(path):
        nonlocal analyzer
        for fs, x, rpm in records(path):
            if analyzer is None or analyzer.n != len(x):
                analyzer = Analyzer(len(x), fs)
            yield prepare(plan, analyzer, x, rpm)

    base = np.stack(list(measures(args.baseline)))
    # epicycle's median: the element of rank round((n-1)/2), per line, of magnitudes and limits.
    k = int(math.floor((base.shape[0] - 1) * 0.5 + 0.5))
    baseline = np.partition(base, k, axis=0)[k]
    rows = []
    for m in measures(args.test):
        rows.append([alr(m[a:b], baseline[a:b]) for a, b in plan["fault_ranges"]])
    if args.output:
        with open(args.output, "w") as f:
            json.dump([[v for v, _ in r] for r in rows], f)
    for i, r in enumerate(rows):
        print(i, " ".join(f"{v:.4f}({n})" for v, n in r), file=sys.stderr)


if __name__ == "__main__":
    main()
