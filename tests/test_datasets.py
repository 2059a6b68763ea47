"""The academic example generator, the file loaders and the time split."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchfuzzy import (
    academic_example,
    gl_difference,
    load_daisy,
    load_io,
    load_table,
    time_split,
)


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
    with pytest.raises(ValueError, match="non-finite value nan at row 1, column 0"):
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
