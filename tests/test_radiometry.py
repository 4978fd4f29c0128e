"""Radiance from pixel values: response recovery (Debevec & Malik 1997), HDR merging, response
files, 8/16-bit linearisation, EXIF exposure normalisation, saturation."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from ffls import display
from ffls.cli.main import main
from ffls.errors import FflsError
from ffls.imaging import linear as R
from ffls.imaging import response as response_recovery
from ffls.imaging.codec import DecodedImage, read_image, write_png

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
MEMORIAL = DATA / "exposure_stack_memorial"


# --------------------------------------------------------------------------------------------
# Synthetic stacks through known curves
# --------------------------------------------------------------------------------------------


def _scurve(x):
    u = np.clip(x, 0, 1) ** (1 / 2.2)
    return 3 * u * u - 2 * u**3  # smoothstep of a gamma-encoded value


def _scurve_inv(y):
    u = 0.5 - np.sin(np.arcsin(1 - 2 * np.clip(y, 0, 1)) / 3)  # inverse smoothstep
    return u**2.2


CURVES = {
    "gamma2.2": (lambda x: np.clip(x, 0, 1) ** (1 / 2.2), lambda y: y**2.2),
    "srgb": (lambda x: display.linear_to_srgb(x).astype(float),
             lambda y: display.srgb_to_linear(y).astype(float)),
    "s-curve": (_scurve, _scurve_inv),
}


def synthetic_stack(forward, h=120, w=160, n=10, seed=0, noise=0.0):
    """A smooth radiance field over ~16 stops (different per channel), 1-stop exposures.

    Codes are 8-bit, rounded; optional Gaussian code noise is added before clipping, as in a
    sensor (a clipped pixel is exactly 255).
    """
    rng = np.random.default_rng(seed)
    field = cv2.GaussianBlur(rng.normal(size=(h, w, 3)).astype(np.float32), (0, 0), 6)
    field = (field - field.min()) / (field.max() - field.min())
    log_e = -11.0 + 11.0 * field
    times = 2.0 ** np.arange(n)
    images = []
    for t in times:
        x = np.exp(log_e) * t
        z = 255 * forward(x) + np.where(x >= 1, 0.0, noise * rng.normal(size=x.shape))
        images.append(np.clip(np.round(z), 0, 255).astype(np.uint8))
    return images, times, np.exp(log_e)


def curve_rms(curve: R.ResponseCurve, inverse, lo=5, hi=250) -> tuple[float, float]:
    """Worst-channel RMS of ln f⁻¹ over codes lo..hi: (best constant removed, anchored at mid)."""
    truth = R.curve_from_function(inverse)[:, 0]
    z = np.arange(lo, hi + 1)
    best, anchored = [], []
    for c in range(3):
        d = curve.log_exposure[z, c] - truth[z]
        best.append(np.sqrt(np.mean((d - d.mean()) ** 2)))
        anchored.append(np.sqrt(np.mean(d**2)))
    return max(best), max(anchored)


@pytest.mark.parametrize("name", list(CURVES))
@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_recovered_log_curve_within_001_rms(name, noise):
    # The additive constant of ln f⁻¹ is unknown from a stack (it is the unit of radiance).
    # The solver fixes g(128) = 0, then ffls shifts it to exp g(128) = 128/255; we compare
    # both after removing the best constant and with that anchor as is.  Codes 0–4 and
    # 251–255 are left out: quantisation makes the dark codes of a gamma curve span up to
    # 2.2/z in ln E each, and the top codes are next to clipping.
    forward, inverse = CURVES[name]
    images, times, _ = synthetic_stack(forward, noise=noise)
    curve = response_recovery.recover_response(images, times)
    best, anchored = curve_rms(curve, inverse)
    assert best < 0.01, (name, noise, best)
    assert anchored < 0.012, (name, noise, anchored)
    # and the result is a response: non-decreasing
    assert np.all(np.diff(curve.log_exposure, axis=0) >= 0)


def test_a_wrong_curve_is_caught_by_the_same_measure():
    images, times, _ = synthetic_stack(CURVES["gamma2.2"][0])
    curve = response_recovery.recover_response(images, times)
    best, _ = curve_rms(curve, CURVES["srgb"][1])  # compare with the wrong truth
    assert best > 0.05


def test_schur_solver_equals_the_full_least_squares_system():
    # Debevec's gsolve: unknowns g(0..L-1) and ln E_i, rows weighted by w, smoothness rows
    # √λ'·w(z)·g''(z), g(mid) = 0.  Solved here directly with dense lstsq.
    rng = np.random.default_rng(1)
    L, P, N = 32, 25, 5
    B = np.log(2.0 ** np.arange(N) / 8)
    lnE = rng.uniform(-2.5, 1.5, P)
    true_g = np.log((np.arange(L) + 0.5) / L) * 1.7
    Z = np.clip(np.searchsorted(true_g, lnE[:, None] + B[None, :]), 0, L - 1)
    lam = 3.0
    g = response_recovery.solve_response(Z, B, smoothness=lam, levels=L)
    w = response_recovery.hat_weights(L)
    keep = (w[Z] ** 2).sum(axis=1) > 0
    Zk = Z[keep]
    Pk = Zk.shape[0]
    lam_eff = lam * Pk * N / L
    rows, rhs = [], []
    for i in range(Pk):
        for j in range(N):
            r = np.zeros(L + Pk)
            r[Zk[i, j]] = w[Zk[i, j]]
            r[L + i] = -w[Zk[i, j]]
            rows.append(r)
            rhs.append(w[Zk[i, j]] * B[j])
    for z in range(1, L - 1):
        r = np.zeros(L + Pk)
        r[[z - 1, z, z + 1]] = math.sqrt(lam_eff) * w[z] * np.array([1.0, -2.0, 1.0])
        rows.append(r)
        rhs.append(0.0)
    A = np.array(rows)
    mid = L // 2
    free = np.delete(np.arange(L + Pk), mid)
    x = np.linalg.lstsq(A[:, free], np.array(rhs), rcond=None)[0]
    full = np.insert(x, mid, 0.0)[:L]
    assert np.allclose(g, full, atol=1e-8)


def test_merge_recovers_radiance_of_a_synthetic_stack():
    forward, inverse = CURVES["srgb"]
    images, times, E = synthetic_stack(forward, noise=0.5)
    curve = response_recovery.recover_response(images, times)
    merged = response_recovery.merge_exposures(images, times, curve)
    ratio = np.log(merged.radiance) - np.log(E)
    ratio -= np.median(ratio.reshape(-1, 3), axis=0)
    assert np.median(np.abs(ratio)) < 0.01
    # the brightest pixels are near clipping even in the shortest exposure: one coarse code
    measurable = np.max(E, axis=-1) * times.min() < 0.8
    assert np.percentile(np.abs(ratio[measurable]), 99) < 0.03
    # with the exact known curve the merge is as good
    exact = response_recovery.merge_exposures(images, times, "srgb")
    d = np.log(exact.radiance) - np.log(E)
    assert np.ptp(np.median(d.reshape(-1, 3), axis=0)) < 0.005  # one scale for all channels
    assert np.median(np.abs(d - np.median(d))) < 0.01


def test_merge_marks_pixels_clipped_in_every_exposure():
    z = np.full((4, 4, 3), 120, np.uint8)
    z[0, 0] = 255
    images = [z, z.copy()]
    images[1][1, 1] = 255
    out = response_recovery.merge_exposures(images, [1.0, 2.0], "srgb")
    assert out.saturated[0, 0] and not out.saturated[1, 1] and out.saturated.sum() == 1
    srgb_curve = R.curve_from_function(display.srgb_to_linear)
    e120 = R.ResponseCurve(srgb_curve, 254).lookup_table(255)[120, 0]
    # (1, 1) is clipped at 2 s: its radiance comes from the 1 s photo alone; elsewhere the
    # two exposures are averaged in ln E: ln e120 − (ln 1 + ln 2)/2
    assert out.radiance[1, 1, 0] == pytest.approx(e120, rel=1e-5)
    assert out.radiance[2, 2, 0] == pytest.approx(e120 / math.sqrt(2), rel=1e-5)


# --------------------------------------------------------------------------------------------
# The Memorial Church stack against Debevec's own radiance map
# --------------------------------------------------------------------------------------------


def _memorial():
    if not MEMORIAL.is_dir():
        pytest.skip(f"real test data not found at {MEMORIAL} (../shared/data beside the repo)")
    paths = sorted(MEMORIAL.glob("memorial00*.png"))
    times = response_recovery.parse_times_file(MEMORIAL / "exposures.txt", [p.name for p in paths])
    images, t = response_recovery.read_stack(paths, times)
    reference = read_image(MEMORIAL / "memorial_reference.hdr").pixels
    return images, t, reference


def test_memorial_stack_beats_opencv_and_reaches_targets():
    images, t, reference = _memorial()
    # exposures.txt is in file order, 32 s (brightest, memorial0061) … 1/1024 s
    assert t[0] == 32 and t[-1] == pytest.approx(1 / 1024)
    assert images[0].mean() > images[-1].mean() * 5
    curve = response_recovery.recover_response(images, t)
    merged = response_recovery.merge_exposures(images, t, curve).radiance
    ours = response_recovery.log_radiance_agreement(merged, reference)
    # OpenCV's defaults, called exactly as a user would
    bgr = [np.ascontiguousarray(im[..., ::-1]) for im in images]
    tf = t.astype(np.float32)
    resp = cv2.createCalibrateDebevec().process(bgr, tf)
    cv_hdr = cv2.createMergeDebevec().process(bgr, tf, resp)[..., ::-1]
    theirs = response_recovery.log_radiance_agreement(cv_hdr, reference)
    assert theirs["correlation"] == pytest.approx(0.988, abs=0.003)  # the baseline
    assert ours["correlation"] >= 0.99 and ours["median_abs"] <= 0.08, ours
    assert ours["correlation"] > theirs["correlation"]
    assert ours["median_abs"] < theirs["median_abs"] / 2
    assert ours["rms"] < theirs["rms"] / 2
    assert ours["pixels"] > 0.99 * reference.shape[0] * reference.shape[1]


# --------------------------------------------------------------------------------------------
# Response files and linearisation
# --------------------------------------------------------------------------------------------


def test_response_file_round_trip_and_linearize(tmp_path):
    images, times, _ = synthetic_stack(CURVES["gamma2.2"][0], h=60, w=80, n=8)
    curve = response_recovery.recover_response(images, times, samples=1500)
    path = tmp_path / "response.json"
    R.write_response(path, curve)
    data = json.loads(path.read_text())
    assert data["format"] == "ffls-response" and len(data["log_exposure"]) == 3
    back = R.read_response(path)
    assert np.allclose(back.log_exposure, curve.log_exposure, atol=1e-6)
    assert np.array_equal(back.measured, curve.measured)
    # linearize: a mid-scale code maps to mid-scale, as with "linear"
    px = np.full((2, 2, 3), 128, np.uint8)
    dec = DecodedImage(px, tmp_path / "x.png", linear=False, white_level=255.0)
    lin = R.linearize(dec, str(path))
    assert np.allclose(lin.radiance, 128 / 255, rtol=1e-5)
    # and a code value z maps to about (z/255)^2.2 relative to it
    px[0, 0] = 64
    lin = R.linearize(dec, back)
    expected = (64 / 128) ** 2.2 * 128 / 255
    assert lin.radiance[0, 0, 1] == pytest.approx(expected, rel=0.03)


def test_sixteen_bit_through_an_eight_bit_curve_interpolates(tmp_path):
    g = R.curve_from_function(lambda y: y**2.2)
    curve = R.ResponseCurve(np.repeat(g, 3, axis=1), 254)
    z8 = np.arange(0, 256, 15, dtype=np.uint8).reshape(1, -1, 1).repeat(3, axis=2)
    z16 = (z8.astype(np.uint16) * 257)
    a = R.linearize(DecodedImage(z8, tmp_path / "a.png", False, 255.0), curve).radiance
    b = R.linearize(DecodedImage(z16, tmp_path / "b.png", False, 65535.0), curve).radiance
    assert np.allclose(a, b, rtol=1e-5)
    # a 16-bit code between two 8-bit ones lands between them (log-domain interpolation)
    mid = np.full((1, 1, 3), 100 * 257 + 128, np.uint16)
    m = R.linearize(DecodedImage(mid, tmp_path / "c.png", False, 65535.0), curve).radiance
    lo = R.linearize(DecodedImage(np.full((1, 1, 3), 100, np.uint8), tmp_path / "d", False,
                                  255.0), curve).radiance
    hi = R.linearize(DecodedImage(np.full((1, 1, 3), 101, np.uint8), tmp_path / "e", False,
                                  255.0), curve).radiance
    assert lo[0, 0, 0] < m[0, 0, 0] < hi[0, 0, 0]


def test_opencv_table_is_accepted_as_a_response(tmp_path):
    lin = np.linspace(0.001, 1.0, 256) ** 1.5
    path = tmp_path / "opencv.csv"
    np.savetxt(path, np.stack([lin, lin, lin], 1), delimiter=",")
    curve = R.read_response(path)
    assert curve.levels == 256
    assert np.exp(curve.log_exposure[128, 0]) == pytest.approx(128 / 255, rel=1e-6)
    ratio = np.exp(curve.log_exposure[255, 0] - curve.log_exposure[128, 0])
    assert ratio == pytest.approx(lin[255] / lin[128], rel=1e-6)


@pytest.mark.parametrize("content, needle", [
    ('{"format": "other"}', "not an ffls-response file"),
    ("not json", "not a valid ffls-response file"),
    ('{"format": "ffls-response", "version": 1, "log_exposure": [[1, 2]]}', "bad log_exposure"),
])
def test_bad_response_files_give_one_line_errors(tmp_path, content, needle):
    p = tmp_path / "r.json"
    p.write_text(content)
    with pytest.raises(R.ResponseFileError) as err:
        R.read_response(p)
    assert needle in str(err.value) and str(p) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(R.ResponseFileError, match="not found"):
        R.read_response(tmp_path / "missing.json")


def test_existing_api_keeps_its_meaning(tmp_path):
    px = np.array([[[0, 128, 255]]], np.uint8)
    p = tmp_path / "a.png"
    write_png(p, px)
    lin = R.load_radiance(p, "linear")
    assert np.allclose(lin.radiance, [[[0, 128 / 255, 1]]])
    assert lin.saturated[0, 0]  # one channel at full scale
    srgb = R.load_radiance(p, "srgb")
    assert srgb.radiance[0, 0, 1] == pytest.approx(0.2158605, rel=1e-5)
    assert np.allclose(display.linear_to_srgb(display.srgb_to_linear(np.linspace(0, 1, 11))),
                       np.linspace(0, 1, 11), atol=1e-6)
    assert isinstance(R.LinearImage(srgb.radiance, srgb.saturated), R.LinearImage)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        auto = R.load_radiance(p, "auto")
    assert np.allclose(auto.radiance, srgb.radiance) and "assuming sRGB" in str(caught[0].message)


def test_saturation_uses_the_curve_level_and_the_decoders_mask(tmp_path):
    px = np.array([[[250, 10, 10], [240, 10, 10]]], np.uint8)
    dec = DecodedImage(px, tmp_path / "a.png", False, 255.0)
    curve = R.ResponseCurve(R.curve_from_function(lambda y: y), 245)
    assert R.linearize(dec, curve).saturated.tolist() == [[True, False]]
    assert R.linearize(dec, "linear").saturated.tolist() == [[False, False]]
    dec.saturated = np.array([[False, True]])
    assert R.linearize(dec, "linear").saturated.tolist() == [[False, True]]


# --------------------------------------------------------------------------------------------
# Exposure normalisation
# --------------------------------------------------------------------------------------------


def _jpeg_with_exif(path, rgb, time, f_number=8.0, iso=100):
    im = Image.fromarray(rgb)
    exif = Image.Exif()
    sub = exif.get_ifd(0x8769)
    sub[0x829A] = time
    sub[0x829D] = f_number
    sub[0x8827] = iso
    im.save(path, exif=exif, quality=100, subsampling=0)


def test_photos_with_different_exif_exposures_agree_after_normalisation(tmp_path):
    rng = np.random.default_rng(0)
    radiance = rng.uniform(0.01, 0.2, (16, 16, 3))
    shots = [("a.jpg", 1 / 60, 8.0, 100), ("b.jpg", 1 / 30, 8.0, 100),  # 2× longer
             ("c.jpg", 1 / 60, 5.6, 100), ("d.jpg", 1 / 60, 8.0, 400)]  # wider, more gain
    for name, t, n, iso in shots:
        gain = (t * 60) * (8.0 / n) ** 2 * (iso / 100)
        code = np.round(255 * display.linear_to_srgb(radiance * gain)).astype(np.uint8)
        _jpeg_with_exif(tmp_path / name, code, t, n, iso)
    paths = [tmp_path / s[0] for s in shots]
    ref = R.reference_exposure(paths)
    assert ref == R.Exposure(1 / 60, 8.0, 100.0)  # two of four share it
    base = R.load_radiance(paths[0], "srgb", ref)
    assert base.exposure_scale == 1.0
    for p, expected in zip(paths[1:], [2.0, (8 / 5.6) ** 2, 4.0], strict=True):
        img = R.load_radiance(p, "srgb", ref)
        assert img.exposure_scale == pytest.approx(expected, rel=1e-6)
        assert np.median(img.radiance / base.radiance) == pytest.approx(1.0, abs=0.03)
        raw = R.load_radiance(p, "srgb")  # without a reference nothing is scaled
        assert np.median(raw.radiance / base.radiance) == pytest.approx(expected, rel=0.05)


def test_parse_times_file_layouts(tmp_path):
    a = tmp_path / "a.txt"
    a.write_text("# times\n1/4\n0.5\n2\n")
    assert response_recovery.parse_times_file(a) == [0.25, 0.5, 2.0]
    b = tmp_path / "b.txt"
    b.write_text("x2.png 2\nx1.png 1/8\n")
    assert response_recovery.parse_times_file(b, ["x1.png", "x2.png"]) == [0.125, 2.0]
    with pytest.raises(FflsError, match="3 exposure times for 2 photos"):
        response_recovery.parse_times_file(a, ["1.png", "2.png"])
    with pytest.raises(FflsError, match="no exposure time for x3.png"):
        response_recovery.parse_times_file(b, ["x1.png", "x3.png"])
    bad = tmp_path / "bad.txt"
    bad.write_text("1/0\n")
    with pytest.raises(FflsError, match="line 1"):
        response_recovery.parse_times_file(bad)


# --------------------------------------------------------------------------------------------
# The CLI
# --------------------------------------------------------------------------------------------


def test_cli_response_writes_curve_plot_and_merge(tmp_path, capsys):
    images, times, E = synthetic_stack(CURVES["s-curve"][0], h=60, w=80, n=9)
    stack = tmp_path / "stack"
    for k, im in enumerate(images):
        write_png(stack / f"img{k}.png", im)
    (tmp_path / "times.txt").write_text("\n".join(f"img{k}.png {t:g}" for k, t in
                                                  enumerate(times)))
    out = tmp_path / "cam" / "response.json"
    rc = main(["response", str(stack), "--times", str(tmp_path / "times.txt"), "-o", str(out),
               "--merge", str(tmp_path / "merged.exr"), "--samples", "2000"])
    assert rc == 0
    assert (tmp_path / "cam" / "response.png").stat().st_size > 10_000
    curve = R.read_response(out)
    best, _ = curve_rms(curve, CURVES["s-curve"][1], 10, 245)
    assert best < 0.02
    merged = read_image(tmp_path / "merged.exr").pixels
    d = np.log(merged) - np.log(E)
    assert np.median(np.abs(d - np.median(d.reshape(-1, 3), 0))) < 0.02
    assert "wrote" in capsys.readouterr().err


def test_cli_response_without_times_names_the_photo(tmp_path, capsys):
    for k in range(3):
        write_png(tmp_path / f"p{k}.png", np.full((4, 4, 3), 50 * k, np.uint8))
    rc = main(["response", str(tmp_path), "-o", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert rc == 1 and "p0.png" in err and "--times" in err and err.count("\n") == 1


def test_windows_read_in_two_looks_equal_the_photo_linearised_whole(tmp_path):
    # A glossy photo's shadows are read after its highlights (`RadianceWindows`): what the two
    # looks read is the whole photo's linearisation there, zero and unsaturated elsewhere, and
    # a window read twice is read once.
    from ffls.imaging.windows import RadianceWindows, load_radiance_windows

    rng = np.random.default_rng(5)
    codes = rng.integers(0, 256, size=(60, 80, 3), dtype=np.uint8)
    codes[10:14, 20:24] = 255
    path = tmp_path / "photo.png"
    write_png(path, codes)
    whole = R.load_radiance(path, "srgb")
    first, second = (5, 30, 10, 40), (35, 58, 50, 79)
    photo = RadianceWindows(path, "srgb")
    photo.read([first])
    got = photo.read([second, first])
    both = load_radiance_windows(path, [first, second], "srgb")
    for image in (got, both):
        for r0, r1, c0, c1 in (first, second):
            np.testing.assert_array_equal(image.radiance[r0:r1, c0:c1],
                                          whole.radiance[r0:r1, c0:c1])
            np.testing.assert_array_equal(image.saturated[r0:r1, c0:c1],
                                          whole.saturated[r0:r1, c0:c1])
        outside = np.ones((60, 80), bool)
        outside[5:30, 10:40] = outside[35:58, 50:79] = False
        assert not image.radiance[outside].any() and not image.saturated[outside].any()
    assert got.saturated[10:14, 20:24].all()
