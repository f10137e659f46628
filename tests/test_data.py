"""Tests of the data pipeline: preprocessing, windows, gathering, scales and bad input."""
from __future__ import annotations

import io
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from complexndm_core.data import frames as D

MEASURED = [c for c in D.KAGGLE_COLS if c != "profile_id"]


def make_frame(lengths: dict[int, int], seed: int = 0) -> pd.DataFrame:
    """A random Kaggle-format frame with ``lengths[pid]`` raw rows per profile, in Kaggle column order."""
    rng = np.random.default_rng(seed)
    parts = []
    for pid, n in lengths.items():
        cols = {c: rng.uniform(-50.0, 120.0, size=n) for c in MEASURED}
        cols["profile_id"] = np.full(n, pid, dtype=np.int64)
        parts.append(pd.DataFrame(cols))
    return pd.concat(parts, ignore_index=True).loc[:, list(D.KAGGLE_COLS)]


def small_dataset(df, **kw):
    kw = {"prediction_length": 2, "estimation_length": 3, "downsample": 2, "val_profiles": (58,),
          "test_profiles": (65, 72), **kw}
    return D.build_dataset(df, **kw)


SPLIT_FRAME = {1: 40, 2: 31, 58: 29, 65: 24, 72: 33}


# ---------------------------------------------------------------------------- preprocessing

def reference_profile(df: pd.DataFrame, pid: int, downsample: int) -> tuple[list, list, dict]:
    """Plain-Python reference of the paper's preprocessing, row by row."""
    records = df.to_dict("records")
    for r in records:
        r["i_s"] = math.sqrt(r["i_d"] ** 2 + r["i_q"] ** 2)
        r["u_s"] = math.sqrt(r["u_d"] ** 2 + r["u_q"] ** 2)
    scales = {c: (100.0 if c in D.TEMPERATURE_COLS else max(abs(r[c]) for r in records))
              for c in D.INPUT_COLS + D.TARGET_COLS}
    rows = [r for r in records if r["profile_id"] == pid]
    blocks = [rows[i:i + downsample] for i in range(0, len(rows), downsample)]
    mean = lambda blk, c: sum(r[c] for r in blk) / len(blk)  # noqa: E731
    u = [[mean(b, c) / scales[c] for c in D.INPUT_COLS] for b in blocks]
    y = [[mean(b, c) / scales[c] for c in D.TARGET_COLS] for b in blocks]
    return u, y, scales


def test_scales_match_hand_computation():
    df = make_frame({1: 9, 2: 6})
    df.loc[3, ["i_d", "i_q"]] = [300.0, 400.0]       # i_s = 500 here, larger than any |i_d| or |i_q|
    df.loc[7, "torque"] = -999.0                     # max *absolute* value, from the other profile
    scales = D.fit_scales(df)
    _, _, ref = reference_profile(df, 1, 4)
    assert set(scales) == set(D.INPUT_COLS) | set(D.TARGET_COLS)
    for c, v in ref.items():
        assert scales[c] == pytest.approx(v, rel=1e-12), c
    assert scales["i_s"] == pytest.approx(500.0)
    assert scales["torque"] == pytest.approx(999.0)
    assert all(scales[c] == 100.0 for c in D.TEMPERATURE_COLS)


def test_zero_column_gets_unit_scale():
    df = make_frame({1: 5}).assign(motor_speed=0.0)
    assert D.fit_scales(df)["motor_speed"] == 1.0


@pytest.mark.parametrize("n_rows,downsample", [(11, 4), (12, 4), (7, 1), (3, 8)])
def test_profile_arrays_match_hand_computation(n_rows, downsample):
    df = make_frame({1: n_rows, 2: 5}, seed=n_rows)
    u_ref, y_ref, scales = reference_profile(df, 1, downsample)
    u, y = D.profile_arrays(df, 1, D.fit_scales(df), downsample=downsample)
    assert u.dtype == np.float32 and y.dtype == np.float32
    assert u.shape == (math.ceil(n_rows / downsample), len(D.INPUT_COLS))
    assert y.shape == (math.ceil(n_rows / downsample), len(D.TARGET_COLS))
    np.testing.assert_allclose(u, np.array(u_ref), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(y, np.array(y_ref), rtol=1e-6, atol=1e-7)


def test_split_arrays_hold_each_profile_in_order():
    df = make_frame(SPLIT_FRAME)
    ds = small_dataset(df)
    for split, ids in ((ds.train, [1, 2]), (ds.val, [58]), (ds.test, [65, 72])):
        assert list(split.profile_slices) == ids
        assert split.u_all.dtype == np.float32 and split.y_all.dtype == np.float32
        assert split.u_all.shape[1] == 10 and split.y_all.shape[1] == 4
        stop = 0
        for pid, (a, b) in split.profile_slices.items():
            assert a == stop
            stop = b
            u, y = D.profile_arrays(df, pid, ds.scales, downsample=2)
            np.testing.assert_array_equal(split.u_all[a:b], u)
            np.testing.assert_array_equal(split.y_all[a:b], y)
        assert stop == split.u_all.shape[0] == split.y_all.shape[0]


def test_validate_frame_returns_clean_copy():
    df = make_frame({1: 6, 2: 4}).iloc[::-1].astype({"profile_id": float})   # non-range index
    out = D.validate_frame(df)
    assert tuple(out.columns) == D.KAGGLE_COLS
    assert isinstance(out.index, pd.RangeIndex) and out.index.equals(pd.RangeIndex(len(df)))
    assert out["profile_id"].dtype == np.int64 and all(out[c].dtype == np.float64 for c in MEASURED)
    np.testing.assert_array_equal(out["pm"].to_numpy(), df["pm"].to_numpy())   # row order kept


def test_column_order_and_extra_columns_do_not_matter():
    df = make_frame(SPLIT_FRAME)
    shuffled = df.loc[:, list(reversed(df.columns))].assign(extra=1.0, note="x")
    a, b = small_dataset(df), small_dataset(shuffled)
    assert a.scales == b.scales
    np.testing.assert_array_equal(a.train.u_all, b.train.u_all)
    np.testing.assert_array_equal(a.test.y_all, b.test.y_all)


# ---------------------------------------------------------------------------- windows

def test_window_counts_and_positions():
    P, L, k = 2, 3, 2
    df = make_frame(SPLIT_FRAME)
    ds = small_dataset(df)
    length = {pid: math.ceil(n / k) for pid, n in SPLIT_FRAME.items()}
    for split, stride in ((ds.train, 1), (ds.val, L), (ds.test, L)):
        for pid, (a, b) in split.profile_slices.items():
            assert b - a == length[pid]
            expected = [s for s in range(0, length[pid], stride) if s + P + L <= length[pid]]
            got = split.starts[split.profile_ids == pid] - a
            assert got.tolist() == expected
        assert split.starts.dtype == np.int64 and split.profile_ids.dtype == np.int64
    n_train = sum(length[p] - (P + L) + 1 for p in (1, 2))
    assert ds.train.num_windows == n_train
    assert ds.val.num_windows == (length[58] - P) // L
    assert ds.test.num_windows == sum((length[p] - P) // L for p in (65, 72))


def test_tiled_windows_cover_profile_in_consecutive_blocks():
    P, L = 2, 3
    ds = small_dataset(make_frame(SPLIT_FRAME))
    a, _ = ds.val.profile_slices[58]
    est = [(s + P - a, s + P + L - a) for s in ds.val.starts]
    assert est[0][0] == P
    assert all(prev[1] == nxt[0] for prev, nxt in zip(est, est[1:]))


def test_windows_never_cross_profile_boundaries():
    P, L = 2, 3
    ds = small_dataset(make_frame(SPLIT_FRAME))
    for split in (ds.train, ds.val, ds.test):
        for s, pid in zip(split.starts, split.profile_ids):
            a, b = split.profile_slices[int(pid)]
            assert a <= s and s + P + L <= b


def test_window_starts_formula():
    for n in range(0, 30):
        for stride in (1, 4):
            expected = [s for s in range(n) if s % stride == 0 and s + 2 + 5 <= n]
            assert D.window_starts(n, 2, 5, stride).tolist() == expected


def direct_windows(u_all, y_all, starts, P, L):
    y_past = np.stack([y_all[s:s + P].reshape(-1) for s in starts])
    u = np.stack([u_all[s + P:s + P + L] for s in starts])
    y = np.stack([y_all[s + P:s + P + L] for s in starts])
    return y_past, u, y


@pytest.mark.parametrize("backend", ["numpy", "jax", "jax-jit"])
def test_gather_windows_matches_direct_slicing(backend):
    P, L = 2, 3
    ds = small_dataset(make_frame(SPLIT_FRAME))
    split = ds.train
    starts = split.starts[np.array([0, 5, 7, split.num_windows - 1])]
    expected = direct_windows(split.u_all, split.y_all, starts, P, L)
    if backend == "numpy":
        got = D.gather_windows(split.u_all, split.y_all, starts, P, L)
        assert all(isinstance(g, np.ndarray) for g in got)
    else:
        args = (jnp.asarray(split.u_all), jnp.asarray(split.y_all), jnp.asarray(starts, jnp.int32))
        fn = D.gather_windows if backend == "jax" else jax.jit(D.gather_windows, static_argnums=(3, 4))
        got = fn(*args, P, L)
        assert all(isinstance(g, jax.Array) for g in got)
    assert [g.shape for g in got] == [(4, P * 4), (4, L, 10), (4, L, 4)]
    for g, e in zip(got, expected):
        np.testing.assert_array_equal(np.asarray(g), e)
    # time-major flattening of y_past: [t0 targets..., t1 targets...]
    np.testing.assert_array_equal(np.asarray(got[0])[1, 4:8], split.y_all[starts[1] + 1])


def test_gather_windows_empty_batch():
    ds = small_dataset(make_frame(SPLIT_FRAME))
    y_past, u, y = D.gather_windows(ds.train.u_all, ds.train.y_all, ds.train.starts[:0], 2, 3)
    assert y_past.shape == (0, 8) and u.shape == (0, 3, 10) and y.shape == (0, 3, 4)


def test_num_samples_subset_size_and_determinism():
    df = make_frame(SPLIT_FRAME)
    full = small_dataset(df).train
    a = small_dataset(df, num_samples=10, seed=3).train
    b = small_dataset(df, num_samples=10, seed=3).train
    c = small_dataset(df, num_samples=10, seed=4).train
    assert a.num_windows == 10 and len(a.profile_ids) == 10
    np.testing.assert_array_equal(a.starts, b.starts)
    assert not np.array_equal(a.starts, c.starts)
    assert len(set(a.starts.tolist())) == 10
    assert set(a.starts.tolist()) <= set(full.starts.tolist())
    lookup = dict(zip(full.starts.tolist(), full.profile_ids.tolist()))
    assert [lookup[s] for s in a.starts.tolist()] == a.profile_ids.tolist()
    everything = small_dataset(df, num_samples=10 * full.num_windows).train
    np.testing.assert_array_equal(everything.starts, full.starts)


def test_num_samples_leaves_val_and_test_alone():
    df = make_frame(SPLIT_FRAME)
    a, b = small_dataset(df), small_dataset(df, num_samples=5)
    np.testing.assert_array_equal(a.val.starts, b.val.starts)
    np.testing.assert_array_equal(a.test.starts, b.test.starts)


# ---------------------------------------------------------------------------- scales

def test_scales_round_trip_through_json_and_apply_to_new_data():
    df = make_frame(SPLIT_FRAME)
    ds = small_dataset(df)
    saved = json.loads(json.dumps(ds.scales))
    assert saved == ds.scales
    again = small_dataset(df, scales=saved)
    np.testing.assert_array_equal(again.train.u_all, ds.train.u_all)
    # New data are normalised with the saved factors, not refitted ones.
    other = make_frame(SPLIT_FRAME, seed=1).assign(torque=lambda d: d.torque * 7.0)
    reused = small_dataset(other, scales=saved)
    assert reused.scales == saved
    u, _ = D.profile_arrays(other, 1, saved, downsample=2)
    np.testing.assert_array_equal(reused.train.u_all[:u.shape[0]], u)
    refit = small_dataset(other)
    j = D.INPUT_COLS.index("torque")
    np.testing.assert_allclose(reused.train.u_all[:, j] * saved["torque"],
                               refit.train.u_all[:, j] * refit.scales["torque"], rtol=1e-5, atol=1e-4)


def test_saved_scales_are_checked():
    df = make_frame(SPLIT_FRAME)
    scales = D.fit_scales(df)
    with pytest.raises(D.DataError, match="'torque'"):
        small_dataset(df, scales={k: v for k, v in scales.items() if k != "torque"})
    with pytest.raises(D.DataError, match="'pm'"):
        small_dataset(df, scales={**scales, "pm": 0.0})


@pytest.mark.parametrize("backend", ["numpy", "jax"])
def test_to_celsius_inverts_normalisation(backend):
    df = make_frame({1: 12, 2: 5})
    scales = D.fit_scales(df)
    _, y = D.profile_arrays(df, 1, scales, downsample=1)
    raw = df.loc[df.profile_id == 1, list(D.TARGET_COLS)].to_numpy()
    y_in = jnp.asarray(y)[None] if backend == "jax" else y[None]         # (1, T, 4)
    celsius = D.to_celsius(y_in, scales)
    assert isinstance(celsius, jax.Array) == (backend == "jax")
    assert celsius.shape == (1,) + y.shape
    np.testing.assert_allclose(np.asarray(celsius)[0], raw, rtol=1e-5, atol=1e-4)


# ---------------------------------------------------------------------------- CSV

def test_csv_round_trip(tmp_path):
    df = make_frame({1: 20, 58: 9})
    path = tmp_path / "measures_v2.csv"
    df.to_csv(path, index=False)
    back = D.read_csv(path)
    assert tuple(back.columns) == D.KAGGLE_COLS
    assert back["profile_id"].dtype == np.int64
    pd.testing.assert_frame_equal(back, D.validate_frame(df))
    np.testing.assert_allclose(back[MEASURED].to_numpy(), df[MEASURED].to_numpy(), rtol=1e-14)
    pd.testing.assert_frame_equal(D.load_frame(str(path)), back)


def test_csv_from_buffer_with_reordered_and_extra_columns():
    df = make_frame({1: 10})
    text = df.loc[:, list(reversed(df.columns))].assign(extra="x").to_csv(index=False)
    buf = io.BytesIO(text.encode())
    D.validate_csv_header(buf)
    assert buf.tell() == 0
    pd.testing.assert_frame_equal(D.read_csv(buf), D.validate_frame(df))


def test_csv_header_check(tmp_path):
    path = tmp_path / "m.csv"
    make_frame({1: 50}).to_csv(path, index=False)
    D.validate_csv_header(path)
    with pytest.raises(D.DataError, match="above the limit"):
        D.validate_csv_header(path, max_bytes=100)
    no_pm = tmp_path / "no_pm.csv"
    make_frame({1: 5}).drop(columns=["pm"]).to_csv(no_pm, index=False)
    with pytest.raises(D.DataError, match="'pm'"):
        D.validate_csv_header(no_pm)


# ---------------------------------------------------------------------------- bad input

def test_missing_file(tmp_path):
    path = tmp_path / "nope.csv"
    with pytest.raises(D.DataError, match="does not exist") as err:
        D.read_csv(path)
    assert str(path) in str(err.value)


def test_directory_is_not_a_csv(tmp_path):
    with pytest.raises(D.DataError, match="not a regular file"):
        D.read_csv(tmp_path)


@pytest.mark.parametrize("content,cause", [
    (b"", "empty"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00", "binary"),
    (b"\xff\xfe\xfa not utf-8\n1,2\n", "UTF-8"),
    (b"hello world, this is a note\nnot a table\n", "lacks the required column"),
])
def test_unreadable_file(tmp_path, content, cause):
    path = tmp_path / "bad.csv"
    path.write_bytes(content)
    with pytest.raises(D.DataError, match=cause) as err:
        D.read_csv(path)
    assert str(path) in str(err.value)


def test_malformed_csv_body(tmp_path):
    path = tmp_path / "ragged.csv"
    text = make_frame({1: 3}).to_csv(index=False)
    path.write_text(text + "1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16\n")
    with pytest.raises(D.DataError, match="could not be parsed as CSV") as err:
        D.read_csv(path)
    assert str(path) in str(err.value)


def test_header_only_csv(tmp_path):
    path = tmp_path / "header.csv"
    path.write_text(",".join(D.KAGGLE_COLS) + "\n")
    with pytest.raises(D.DataError, match="no rows"):
        D.read_csv(path)


def test_missing_columns_are_named():
    df = make_frame({1: 5}).drop(columns=["pm", "torque"])
    with pytest.raises(D.DataError, match="'pm', 'torque'"):
        D.validate_frame(df)
    with pytest.raises(D.DataError, match="'torque'"):
        small_dataset(df)


def test_nan_values_are_named_with_count():
    df = make_frame(SPLIT_FRAME)
    df.loc[[2, 5, 9], "ambient"] = np.nan
    with pytest.raises(D.DataError, match=r"column 'ambient' has 3 missing \(NaN\)"):
        small_dataset(df)


def test_infinite_values_are_named_with_count():
    df = make_frame({1: 6})
    df.loc[1, "i_d"] = np.inf
    with pytest.raises(D.DataError, match="column 'i_d' has 1 infinite"):
        D.validate_frame(df)


def test_non_numeric_text_is_named_with_count(tmp_path):
    df = make_frame({1: 8}).astype({"coolant": object, "pm": object})
    df.loc[[1, 4], "coolant"] = "warm"
    df.loc[6, "pm"] = "n/a"
    path = tmp_path / "text.csv"
    df.to_csv(path, index=False)
    with pytest.raises(D.DataError) as err:
        D.read_csv(path)
    msg = str(err.value)
    assert "column 'coolant' has 2 non-numeric value(s)" in msg and "'warm'" in msg
    assert "column 'pm' has 1 missing (NaN)" in msg


def test_nan_like_text_counts_as_missing_not_non_numeric():
    df = make_frame({1: 6}).astype({"u_d": object})
    df.loc[0, "u_d"] = "abc"
    df.loc[1, "u_d"] = "nan"
    df.loc[2, "u_d"] = None
    with pytest.raises(D.DataError) as err:
        D.validate_frame(df)
    assert "column 'u_d' has 1 non-numeric value(s) (e.g. 'abc') and 2 missing (NaN) value(s)" in str(err.value)


def test_non_integer_profile_id():
    df = make_frame({1: 4}).astype({"profile_id": float})
    df.loc[2, "profile_id"] = 1.5
    with pytest.raises(D.DataError, match="column 'profile_id' has 1 non-integer"):
        D.validate_frame(df)


@pytest.mark.parametrize("kw,named", [({"val_profiles": (99,)}, "validation profile(s) 99"),
                                      ({"test_profiles": (65, 77)}, "test profile(s) 77")])
def test_absent_split_profile_is_named(kw, named):
    with pytest.raises(D.DataError, match=named.replace("(", r"\(").replace(")", r"\)")):
        small_dataset(make_frame(SPLIT_FRAME), **kw)


def test_overlapping_splits_are_rejected():
    with pytest.raises(D.DataError, match="both validation and test"):
        small_dataset(make_frame(SPLIT_FRAME), val_profiles=(58, 65))


def test_short_profile_is_skipped_with_warning():
    P, L, k = 2, 3, 2
    df = make_frame({**SPLIT_FRAME, 7: 2 * (P + L) - 2})      # 4 steps after downsampling: too short
    with pytest.warns(D.DataWarning, match="Profile 7") as record:
        ds = small_dataset(df)
    assert len(record) == 1
    assert len(ds.warnings) == 1 and "Profile 7" in ds.warnings[0] and "training" in ds.warnings[0]
    assert 7 not in ds.train.profile_slices and 7 not in ds.train.profile_ids
    exact = make_frame({**SPLIT_FRAME, 7: 2 * (P + L) - 1})   # 5 steps: exactly one window
    assert 7 in small_dataset(exact).train.profile_slices


def test_split_without_windows_is_an_error():
    df = make_frame({**SPLIT_FRAME, 58: 5})
    with pytest.warns(D.DataWarning, match="Profile 58"):
        with pytest.raises(D.DataError, match="validation split has no windows"):
            small_dataset(df)


def test_no_training_profiles_is_an_error():
    df = make_frame({58: 30, 65: 30, 72: 30})
    with pytest.raises(D.DataError, match="training split has no profiles"):
        small_dataset(df)


@pytest.mark.parametrize("kw", [{"prediction_length": 0}, {"estimation_length": -1}, {"downsample": 1.5},
                                {"num_samples": -1}])
def test_bad_arguments(kw):
    with pytest.raises(D.DataError, match=next(iter(kw))):
        small_dataset(make_frame(SPLIT_FRAME), **kw)


def test_errors_are_value_errors():
    assert issubclass(D.DataError, ValueError)


# ---------------------------------------------------------------------------- synthetic bench

def test_synthetic_source_builds_default_dataset():
    pytest.importorskip("complexndm_core.data.bench")
    df = D.load_frame("synthetic", seed=0)
    assert tuple(df.columns) == D.KAGGLE_COLS
    assert isinstance(df.index, pd.RangeIndex)
    assert {58, 65, 72} <= set(df["profile_id"].unique().tolist())
    ds = D.build_dataset(df, num_samples=64)
    assert ds.train.num_windows == 64 and ds.val.num_windows > 0 and ds.test.num_windows > 0
