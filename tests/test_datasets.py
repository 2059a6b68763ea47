"""The data generators (academic example, known-truth fractional systems), loaders, time split."""

from __future__ import annotations

import gzip
import math
import warnings

import numpy as np
import pytest
import torch

from torchfuzzy import (
    EXCITATIONS,
    NONLINEARITIES,
    academic_example,
    fractional_hammerstein,
    fractional_narx,
    gl_difference,
    load_daisy,
    load_io,
    load_table,
    time_split,
)
from torchfuzzy.datasets import Table


def test_academic_example_is_the_specified_system():
    u, y, y0 = academic_example(400, seed=3)
    assert u.shape == y.shape == y0.shape == (400,) and y.dtype == torch.float64
    # y0 satisfies SPEC §5.1 at every k, checked with the independent operator.
    a = 0.6
    dy, du, du2 = (gl_difference(s, a) for s in (y0, u, u * u))
    k = torch.arange(2, 400)
    rhs = (
        0.1 * dy[k - 1]
        + 0.2 * dy[k - 2] * dy[k - 1]
        + 0.4 * du[k - 1]
        + 0.2 * du[k - 2]
        + 0.5 * 0.4 * du2[k - 1]
        + 0.5 * 0.2 * du2[k - 2]
    )
    torch.testing.assert_close(y0[k], rhs, rtol=0, atol=1e-12)
    assert y0[0].item() == 0.0  # zero initial history
    v = y - y0
    assert 0.008 < v.var().item() < 0.012 and abs(v.mean().item()) < 0.015


def test_academic_example_seeding_and_noise_free():
    a = academic_example(200, seed=5)
    b = academic_example(200, seed=5)
    c = academic_example(200, seed=6)
    assert all(torch.equal(p, q) for p, q in zip(a, b))
    assert not torch.equal(a[0], c[0])
    _u, y, y0 = academic_example(200, seed=5, noise_var=0.0)
    assert torch.equal(y, y0)


def test_academic_example_reproduces_spec_least_squares_floor():
    # SPEC §5.1: LS on the true structure, α = 0.6, seed 1 gives train MSE 0.0114.
    u, y, _ = academic_example(1000, seed=1)
    dy, du, du2 = (gl_difference(s, 0.6) for s in (y, u, u * u))
    k = torch.arange(2, 1000)
    X = torch.stack(
        [dy[k - 1], dy[k - 2] * dy[k - 1], du[k - 1], du[k - 2], du2[k - 1], du2[k - 2]], 1
    )
    train = k < 500
    theta = torch.linalg.lstsq(X[train], y[k][train, None]).solution[:, 0]
    residual = y[k] - X @ theta
    assert residual[train].square().mean().item() == pytest.approx(0.0114, abs=5e-5)
    assert residual[~train].square().mean().item() == pytest.approx(0.0137, abs=3e-4)
    torch.testing.assert_close(
        theta, torch.tensor([0.1, 0.2, 0.4, 0.2, 0.2, 0.1], dtype=torch.float64), rtol=0, atol=0.05
    )


def test_academic_example_bad_arguments():
    with pytest.raises(ValueError, match="n must be"):
        academic_example(2)
    with pytest.raises(ValueError, match="noise_var"):
        academic_example(10, noise_var=-1.0)


@pytest.mark.parametrize(("n", "seed", "escape"), [(3000, 3, 1975), (6000, 1, 4920)])
def test_academic_example_refuses_a_run_that_blows_up(n, seed, escape):
    # The product term is only locally stable: seed 3 overflowed from sample 1989 with nothing
    # but a RuntimeWarning. Now a clear error says where, and what length works.
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow RuntimeWarning escapes either
        with pytest.raises(ValueError, match=rf"blows up at sample {escape} .*n <= {escape}"):
            academic_example(n, seed=seed)
        _, _, y0 = academic_example(escape, seed=seed)
    assert bool(torch.isfinite(y0).all()) and y0.abs().max() < 10



GENERATORS = {
    "hammerstein": lambda n, **kw: fractional_hammerstein(n, alpha=kw.pop("alpha", 0.3), **kw),
    "narx": fractional_narx,
}


def _shift(z: torch.Tensor, lag: int) -> torch.Tensor:
    return torch.cat([z.new_zeros(lag), z[:-lag]])


@pytest.mark.parametrize("name", sorted(GENERATORS))
@pytest.mark.parametrize("excitation", EXCITATIONS)
def test_generators_seeded_shapes(name, excitation):
    make = GENERATORS[name]
    a, b, c = (make(300, excitation=excitation, seed=s) for s in (4, 4, 5))
    for t in a:
        assert t.shape == (300,) and t.dtype == torch.float64 and bool(torch.isfinite(t).all())
    assert all(torch.equal(p, q) for p, q in zip(a, b))
    assert not torch.equal(a[0], c[0]) and not torch.equal(a[1], c[1])
    assert a[2][0].item() == 0.0  # zero initial history: y0(0) has no past to respond to


@pytest.mark.parametrize("name", sorted(GENERATORS))
@pytest.mark.parametrize("noise", [0.01, 0.05])
def test_generators_noise_is_the_stated_fraction_of_output_variance(name, noise):
    _u, y, y0 = GENERATORS[name](20000, noise=noise, seed=2)
    # The sample variance of 2e4 Gaussian draws is within ±5 % of its mean with ~1e-6 failure
    # odds (its relative std is sqrt(2/2e4) = 1 %).
    ratio = (y - y0).var().item() / y0.var().item()
    assert ratio == pytest.approx(noise, rel=0.05)
    assert abs((y - y0).mean().item()) < 5 * (noise * y0.var().item() / 20000) ** 0.5
    _, y_clean, y0_clean = GENERATORS[name](500, noise=0.0, seed=2)
    assert torch.equal(y_clean, y0_clean)


@pytest.mark.parametrize("nonlinearity", ["identity", "tanh"])
def test_hammerstein_equals_fractional_arx_solved_as_one_linear_system(nonlinearity):
    # Oracle: y0 = -a1 S1 W y0 - a2 S2 W y0 + (b1 S1 W + b2 S2 W) f(u), with W the dense GL matrix
    # from gl_difference and S_i the delay by i, solved at once instead of step by step.
    n, alpha = 300, 0.7
    u, _, y0 = fractional_hammerstein(
        n, alpha=alpha, nonlinearity=nonlinearity, excitation="white", noise=0.0, seed=3
    )
    W = gl_difference(torch.eye(n, dtype=torch.float64), alpha, dim=0)
    S1, S2 = (torch.diag(torch.ones(n - i, dtype=torch.float64), -i) for i in (1, 2))
    a1, a2, b1, b2 = -0.35, 0.1, 1.0, 0.5
    A = torch.eye(n, dtype=torch.float64) + (a1 * S1 + a2 * S2) @ W
    v = u if nonlinearity == "identity" else torch.tanh(2 * u)
    rhs = (b1 * S1 + b2 * S2) @ W @ v
    expected = torch.linalg.solve_triangular(A, rhs[:, None], upper=False)[:, 0]
    torch.testing.assert_close(y0, expected, rtol=0, atol=1e-11)


def test_hammerstein_nonlinearities_and_long_recursion():
    # Past one block of the blockwise GL sum (4096 samples) the equation still holds exactly.
    n, alpha = 4500, 0.3
    k = torch.arange(2, n)
    for name, f in NONLINEARITIES.items():
        u, _, y0 = fractional_hammerstein(n, alpha=alpha, nonlinearity=name, noise=0.0, seed=1)
        dy = gl_difference(y0, alpha)
        dv = gl_difference(torch.from_numpy(f(u.numpy())), alpha)
        rhs = 0.35 * dy[k - 1] - 0.1 * dy[k - 2] + dv[k - 1] + 0.5 * dv[k - 2]
        torch.testing.assert_close(y0[k], rhs, rtol=0, atol=1e-10)


def test_hammerstein_with_its_own_input_order():
    """alpha_u: Δ^β of f(u), Δ^α of y0, each its own order (checked against gl_difference)."""
    n, alpha, beta = 2000, 0.3, 0.7
    u, _, y0 = fractional_hammerstein(n, alpha=alpha, alpha_u=beta, noise=0.0, seed=4)
    dy, dv = gl_difference(y0, alpha), gl_difference(torch.tanh(2 * u), beta)
    k = torch.arange(2, n)
    rhs = 0.35 * dy[k - 1] - 0.1 * dy[k - 2] + dv[k - 1] + 0.5 * dv[k - 2]
    torch.testing.assert_close(y0[k], rhs, rtol=0, atol=1e-10)
    same = fractional_hammerstein(300, alpha=alpha, alpha_u=alpha, seed=4)
    torch.testing.assert_close(same, fractional_hammerstein(300, alpha=alpha, seed=4), rtol=0,
                               atol=0)
    with pytest.raises(ValueError, match="alpha_u must lie in"):
        fractional_hammerstein(300, alpha=alpha, alpha_u=1.5)


def test_narx_is_the_specified_system():
    n, alpha = 4500, 0.5
    u, _, y0 = fractional_narx(n, alpha=alpha, excitation="steps", noise=0.0, seed=7)
    dy, du = gl_difference(y0, alpha), gl_difference(u, alpha)
    k = torch.arange(2, n)
    s1 = torch.tanh(dy[k - 1])
    rhs = 0.5 * s1 - 0.2 * dy[k - 2] + 0.6 * du[k - 1] + 0.3 * du[k - 2] - 0.4 * s1 * du[k - 1]
    torch.testing.assert_close(y0[k], rhs, rtol=0, atol=1e-10)
    assert y0[1].item() == pytest.approx(0.6 * du[0].item() - 0.4 * math.tanh(0) * du[0].item())


def test_generators_bounded_at_1e5_samples():
    # The docstrings' bounds, from |Δ^α x| <= 2 max|x| (0 < α <= 1) and the contraction.
    u, y, y0 = fractional_hammerstein(
        100_000, alpha=0.8, nonlinearity="quadratic", excitation="filtered_noise", seed=11
    )
    v = u + 0.5 * u * u
    assert bool(torch.isfinite(y).all())
    assert y0.abs().max().item() <= 2 * 1.5 * v.abs().max().item() / 0.1
    u, y, y0 = fractional_narx(100_000, alpha=0.9, excitation="white", seed=11)
    assert bool(torch.isfinite(y).all())
    assert y0.abs().max().item() <= (0.5 + 2.6 * u.abs().max().item()) / 0.6
    # Stationary, not drifting: the last tenth has the spread of the first.
    head, tail = y0[:10_000].std().item(), y0[-10_000:].std().item()
    assert 0.8 < tail / head < 1.25


def test_excitations():
    u, _, _ = fractional_hammerstein(2000, alpha=0.5, excitation="steps", seed=1)
    change = torch.nonzero(u[1:] != u[:-1])[:, 0] + 1
    holds = torch.diff(torch.cat([torch.tensor([0]), change]))
    assert holds.min().item() >= 10 and holds.max().item() <= 40
    assert u.abs().max().item() <= 1.0 and len(torch.unique(u)) > 40
    u, _, _ = fractional_narx(20000, excitation="filtered_noise", seed=1)
    assert u.var().item() == pytest.approx(1.0, abs=0.1)
    lag1 = torch.corrcoef(torch.stack([u[1:], u[:-1]]))[0, 1].item()
    assert lag1 == pytest.approx(0.8, abs=0.03)


def test_generators_bad_arguments():
    for alpha in (0.0, -0.5, 1.2, math.nan):
        with pytest.raises(ValueError, match=r"alpha must lie in \(0, 1\]"):
            fractional_hammerstein(10, alpha=alpha)
        with pytest.raises(ValueError, match=r"alpha must lie in \(0, 1\]"):
            fractional_narx(10, alpha=alpha)
    with pytest.raises(ValueError, match=r"unknown nonlinearity 'cubic'; valid .*'tanh'"):
        fractional_hammerstein(10, alpha=0.5, nonlinearity="cubic")
    with pytest.raises(ValueError, match=r"unknown excitation 'sine'; valid values are .*'steps'"):
        fractional_narx(10, excitation="sine")
    with pytest.raises(ValueError, match=r"noise .* fraction of the output variance"):
        fractional_narx(10, noise=-0.1)
    with pytest.raises(ValueError, match="n must be"):
        fractional_hammerstein(2, alpha=0.5)
    with pytest.raises(TypeError):
        fractional_hammerstein(10)  # the order of a known-truth system is always stated


def test_text_formats(tmp_path):
    data = np.array([[1.0, -2.5, 3e-3], [4.0, 5.0, 6.0], [7.0, 8.0, 9.5]])
    (tmp_path / "ws.txt").write_text("\n".join(" ".join(map(str, r)) for r in data) + "\n")
    (tmp_path / "c.csv").write_text(
        "# comment\nu1,u2,y\n" + "\n".join(",".join(map(str, r)) for r in data) + "\n\n"
    )
    (tmp_path / "s.dat").write_text("\n".join(";".join(map(str, r)) for r in data))
    for name in ("ws.txt", "c.csv", "s.dat"):
        table = load_table(tmp_path / name)
        np.testing.assert_array_equal(table.data.numpy(), data)
    table = load_table(tmp_path / "c.csv")
    assert table.columns == ["u1", "u2", "y"]
    u, y = load_io(tmp_path / "c.csv", inputs=["u2"], output="y")
    assert u.shape == (3, 1) and torch.equal(y, torch.tensor([3e-3, 6.0, 9.5], dtype=torch.float64))
    u, y = load_io(tmp_path / "ws.txt")  # default: last column out, the rest in
    assert u.shape == (3, 2) and y[1].item() == 6.0
    u, y = load_io(tmp_path / "ws.txt", output=0)
    assert u.shape == (3, 2) and y[1].item() == 4.0


def test_archives(tmp_path):
    data = np.random.default_rng(0).standard_normal((20, 2))
    np.savez(tmp_path / "one.npz", data=data)
    np.savez(tmp_path / "cols.npz", u=data[:, 0], y=data[:, 1])
    np.savez(tmp_path / "two.npz", a=data, b=data)
    np.testing.assert_array_equal(load_table(tmp_path / "one.npz").data.numpy(), data)
    t = load_table(tmp_path / "cols.npz")
    assert t.columns == ["u", "y"]
    np.testing.assert_array_equal(t.data.numpy(), data)
    with pytest.raises(ValueError, match="key=NAME"):
        load_table(tmp_path / "two.npz")
    np.testing.assert_array_equal(load_table(tmp_path / "two.npz", key="b").data.numpy(), data)
    scipy_io = pytest.importorskip("scipy.io")
    scipy_io.savemat(tmp_path / "d.mat", {"robot_arm_dat": data})
    np.testing.assert_array_equal(load_table(tmp_path / "d.mat").data.numpy(), data)


def test_loader_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such data file"):
        load_table(tmp_path / "missing.txt")
    with pytest.raises(FileNotFoundError, match="DaISy"):
        load_daisy(tmp_path / "robot_arm.txt")
    (tmp_path / "bad.csv").write_text("u,y\n1,2\n3,x4\n")
    with pytest.raises(ValueError, match=r"line 3, column 2: 'x4' is not a number"):
        load_table(tmp_path / "bad.csv")
    (tmp_path / "ragged.txt").write_text("1 2\n3 4 5\n")
    with pytest.raises(ValueError, match="line 2: expected 2 values, got 3"):
        load_table(tmp_path / "ragged.txt")
    (tmp_path / "empty.txt").write_text("# nothing\n")
    with pytest.raises(ValueError, match="no numeric rows"):
        load_table(tmp_path / "empty.txt")
    (tmp_path / "nan.txt").write_text("1 2\nnan 4\n")
    with pytest.raises(ValueError, match=r"nan\.txt, line 2, column 1: non-finite value nan"):
        load_table(tmp_path / "nan.txt")
    (tmp_path / "ok.txt").write_text("1 2\n3 4\n")
    with pytest.raises(ValueError, match=r"column 5 does not exist.*index 0..1"):
        load_io(tmp_path / "ok.txt", output=5)


def test_robot_arm_file(robot_arm_path):
    u, y = load_daisy(robot_arm_path)
    assert u.shape == y.shape == (1024,)
    assert u[0].item() == pytest.approx(2.2183165e-01) and y[0].item() == pytest.approx(
        -1.7703630e-01
    )


def test_time_split():
    u, y = torch.arange(10.0), torch.arange(10.0) * 2
    (ut, _yt), (uv, yv) = time_split(u, y)
    assert torch.equal(ut, u[:5]) and torch.equal(yv, y[5:])
    (ut, _), (uv, _) = time_split(torch.zeros(2, 10, 1), torch.zeros(2, 10, 1), train_fraction=0.7)
    assert ut.shape == (2, 7, 1) and uv.shape == (2, 3, 1)
    with pytest.raises(ValueError, match="train_fraction"):
        time_split(u, y, train_fraction=1.0)
    with pytest.raises(ValueError, match="empty part"):
        time_split(u, y, train_fraction=0.01)
    with pytest.raises(ValueError, match="same length"):
        time_split(u, y[:5])


def test_load_io_single_input_name_or_index(tmp_path):
    (tmp_path / "d.csv").write_text("time,voltage,current\n0,1,2\n1,3,4\n")
    u, y = load_io(tmp_path / "d.csv", inputs="voltage", output="current")
    assert u.shape == (2, 1) and u[:, 0].tolist() == [1.0, 3.0] and y.tolist() == [2.0, 4.0]
    u, _ = load_io(tmp_path / "d.csv", inputs=1, output=2)
    assert u.shape == (2, 1) and u[:, 0].tolist() == [1.0, 3.0]
    u, _ = load_io(tmp_path / "d.csv", inputs=("time", "voltage"), output=-1)
    assert u.shape == (2, 2)


def test_non_finite_positions_count_from_1(tmp_path):
    # Like "line 3, column 2: 'x4' is not a number": the file's own line, skipped lines counted.
    (tmp_path / "nan.csv").write_text("# note\nu,y\n\n1,2\n3,inf\n")
    with pytest.raises(ValueError, match=r"line 5, column 2: non-finite value inf; remove"):
        load_table(tmp_path / "nan.csv")
    data = np.ones((4, 3))
    data[2, 0] = np.nan
    np.savez(tmp_path / "nan.npz", data=data)
    with pytest.raises(ValueError, match=r"row 3, column 1 \(counting from 1\)"):
        load_table(tmp_path / "nan.npz")


def _mat_v73_header() -> bytes:
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024"
    return text.ljust(116, b" ") + bytes(8) + b"\x00\x02IM"


def test_mat_v73_is_refused_clearly(tmp_path):
    # A v7.3 file is HDF5 behind the MATLAB header; scipy raises NotImplementedError for it.
    path = tmp_path / "rec.mat"
    path.write_bytes(_mat_v73_header() + b"\x89HDF\r\n\x1a\n" + bytes(64))
    with pytest.raises(ValueError, match=r"MATLAB v7\.3 \(HDF5\).*'-v7'.*CSV or \.npz"):
        load_table(path)


def test_mat_not_implemented_by_scipy_is_refused_clearly(tmp_path, monkeypatch):
    scipy_io = pytest.importorskip("scipy.io")

    def v73(*args, **kwargs):
        raise NotImplementedError("Please use HDF reader for matlab v7.3 files, e.g. h5py")

    monkeypatch.setattr(scipy_io, "loadmat", v73)
    (tmp_path / "d.mat").write_bytes(bytes(200))
    with pytest.raises(ValueError, match=r"MATLAB v7\.3 \(HDF5\)"):
        load_table(tmp_path / "d.mat")


@pytest.mark.parametrize(
    "text", ["t;v\n1,5;2,3\n", "1,5;2,3\n1,7;2,4\n", "1,5 2,3\n", "t v\n0,0 1,25\n", "1,5\t2,3\n"]
)
def test_decimal_comma_gets_a_hint(tmp_path, text):
    (tmp_path / "de.txt").write_text(text)
    with pytest.raises(ValueError, match=r"comma as the decimal separator.*'\.'"):
        load_table(tmp_path / "de.txt")


def test_semicolon_table_with_points_still_reads(tmp_path):
    (tmp_path / "s.csv").write_text("t;v\n1.5;2\n2.5;3\n")
    table = load_table(tmp_path / "s.csv")
    assert table.columns == ["t", "v"] and table.data.tolist() == [[1.5, 2.0], [2.5, 3.0]]


def test_quoted_header_and_bom(tmp_path):
    (tmp_path / "q.csv").write_text('"time","voltage"\n0,"1.5"\n1,2\n', encoding="utf-8-sig")
    table = load_table(tmp_path / "q.csv")
    assert table.columns == ["time", "voltage"] and table.data.tolist() == [[0, 1.5], [1, 2]]
    u, y = load_io(tmp_path / "q.csv", inputs="time", output="voltage")
    assert u.shape == (2, 1) and y.tolist() == [1.5, 2.0]


def test_gzip_text_is_read(tmp_path):
    with gzip.open(tmp_path / "robot_arm.dat.gz", "wt") as f:
        f.write("1.0 2.0\n3.0 4.0\n")
    u, y = load_daisy(tmp_path / "robot_arm.dat.gz")
    assert u.tolist() == [1.0, 3.0] and y.tolist() == [2.0, 4.0]
    (tmp_path / "broken.gz").write_bytes(gzip.compress(b"1 2\n3 4\n")[:12])
    with pytest.raises(ValueError, match="damaged gzip file"):
        load_table(tmp_path / "broken.gz")


def test_spreadsheets_and_binary_files_are_named_unsupported(tmp_path):
    import zipfile

    with zipfile.ZipFile(tmp_path / "data.xlsx", "w") as z:
        z.writestr("xl/workbook.xml", "<workbook/>")
    junk = bytes(range(256)) * 4
    (tmp_path / "data.bin").write_bytes(junk)
    (tmp_path / "data.csv").write_bytes(b"\xd0\xcf\x11\xe0\x00\x01" + junk)  # an .xls renamed
    with pytest.raises(ValueError, match=r"spreadsheet .* not a supported data format.*CSV") as e:
        load_table(tmp_path / "data.xlsx")
    assert "PK" not in str(e.value) and "\\x" not in str(e.value)
    for name in ("data.bin", "data.csv"):
        with pytest.raises(ValueError, match=r"binary file, not a supported data format") as e:
            load_table(tmp_path / name)
        assert "\\x" not in str(e.value) and "\ufffd" not in str(e.value)


def test_non_utf8_header_is_one_clear_line(tmp_path):
    (tmp_path / "l1.csv").write_bytes("# run 3\nt,temperature \xb0C\n0,1\n".encode("latin-1"))
    with pytest.raises(ValueError, match=r"l1.csv, line 2: byte 0xb0 is not UTF-8.*save") as e:
        load_table(tmp_path / "l1.csv")
    assert "\n" not in str(e.value) and "\ufffd" not in str(e.value)


def test_academic_square_inside_or_outside_the_difference():
    """The two readings of the paper's u² term (issue 11) first differ at k = 2, where
    Δ^α[u²](1) = u1² - α u0² and (Δ^α u(1))² = (u1 - α u0)², weighted by p2·b1 = 0.2."""
    alpha = 0.6
    u, _, y0_in = academic_example(50, seed=4, noise_var=0.0, alpha=alpha)
    _, _, y0_out = academic_example(50, seed=4, noise_var=0.0, alpha=alpha, square="outside")
    torch.testing.assert_close(y0_in[:2], y0_out[:2], rtol=0, atol=1e-14)
    u0, u1 = float(u[0]), float(u[1])
    expected = 0.2 * ((u1 - alpha * u0) ** 2 - (u1**2 - alpha * u0**2))
    assert float(y0_out[2] - y0_in[2]) == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match=r"unknown square 'both'.*'inside', 'outside'"):
        academic_example(50, square="both")


@pytest.mark.parametrize(
    ("name", "is_time"),
    [("time", True), ("t", True), ("Time [s]", True), ("TIMESTAMP", True), ("t_ms", True),
     ("time (min)", True), ("temp", False), ("u", False), ("timer", False), ("t_out", False)],
)
def test_time_column_is_a_leading_increasing_column_named_like_time(name, is_time):
    data = torch.tensor([[0.0, 1.0], [0.5, 2.0], [1.0, 0.0]], dtype=torch.float64)
    assert Table(data, [name, "y"]).time_column() == (0 if is_time else None)
    assert Table(data.flip(0), [name, "y"]).time_column() is None  # decreasing: a signal
    assert Table(data[:, [1, 0]], ["y", name]).time_column() is None  # not leading
    assert Table(data).time_column() is None  # no header, no names
    # a recorded time axis by its name, wherever it stands, if it increases
    assert Table(data[:, [1, 0]], ["y", name]).time_column(name) == 1
    assert Table(data.flip(0)[:, [1, 0]], ["y", name]).time_column(name) is None


def test_load_io_leaves_the_time_axis_out_of_the_inputs(tmp_path):
    (tmp_path / "d.csv").write_text("time,voltage,current\n0,1,2\n1,3,4\n2,5,7\n")
    u, y = load_io(tmp_path / "d.csv")
    assert u[:, 0].tolist() == [1.0, 3.0, 5.0] and u.shape == (3, 1)
    assert y.tolist() == [2.0, 4.0, 7.0]


def test_a_workspace_archive_with_scalars_and_named_signals(tmp_path):
    u, y = np.arange(6.0), np.arange(6.0) ** 2
    # A scalar (the sampling time) is never a column.
    np.savez(tmp_path / "ws.npz", Ts=np.array(0.01), u=u, y=y, gain=np.array([[2.0]]))
    t = load_table(tmp_path / "ws.npz")
    assert t.columns == ["u", "y"] and t.data[:, 1].tolist() == y.tolist()
    # Vectors of another length (parameters) need the signals named.
    np.savez(tmp_path / "ws2.npz", p=np.array([1.0, 2.0, 3.0]), u=u, y=y)
    with pytest.raises(ValueError, match=r"p \(3,\), u \(6,\), y \(6,\).*signals=.*--inputs"):
        load_table(tmp_path / "ws2.npz")
    t = load_table(tmp_path / "ws2.npz", signals=["u"])
    assert t.columns == ["u", "y"]
    u_io, y_io = load_io(tmp_path / "ws2.npz", inputs="u", output="y")
    assert u_io[:, 0].tolist() == u.tolist() and y_io.tolist() == y.tolist()


@pytest.mark.parametrize(
    ("name", "unit"),
    [("temperature [°C]", "°C"), ("voltage (V)", "V"), ("flow [l/min]", "l/min"), ("T[K]", "K"),
     ("u", None), ("y(k)", None), ("x []", None)],
)
def test_a_column_name_states_its_unit_in_trailing_brackets(name, unit):
    from torchfuzzy.datasets import column_unit

    assert column_unit(name) == unit
