"""Figures: axes and lines as documented, shape errors, atomic PNG writes, no pyplot state."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest
import torch
from matplotlib.figure import Figure

from torchfuzzy.plots import plot_alpha, plot_fit, plot_io, plot_memberships, save_figure

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _history(n_pred: int = 4, n_sim: int = 3) -> list[dict]:
    h = [{"iteration": i, "alpha": 0.5 + 0.02 * i, "cost": 0.1 / (i + 1), "stage": "prediction"}
         for i in range(n_pred)]
    h += [{"iteration": i, "alpha": 0.6 - 0.01 * i, "cost": 0.05 / (i + 1), "stage": "simulation"}
          for i in range(n_sim)]
    return h


@pytest.mark.parametrize("shape", [(200,), (200, 1), (1, 200, 1)])
def test_plot_io_accepts_the_documented_shapes(shape: tuple[int, ...]) -> None:
    u = torch.randn(shape)
    y = np.random.default_rng(0).normal(size=shape)
    fig = plot_io(u, y, title="academic example")
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 2
    assert fig.get_suptitle() == "academic example"
    assert [len(ax.get_lines()) for ax in fig.axes] == [1, 1]
    np.testing.assert_allclose(fig.axes[0].get_lines()[0].get_ydata(), u.reshape(-1).numpy())
    assert fig.axes[0].get_ylabel() == "u" and fig.axes[1].get_ylabel() == "y"


def test_plot_io_one_panel_per_input_with_names_and_split() -> None:
    u = torch.randn(1, 100, 3, dtype=torch.float64, requires_grad=True)  # detached inside
    fig = plot_io(u, torch.randn(100), input_names=["torque", "a", "b"], split=50)
    assert len(fig.axes) == 4
    assert [ax.get_ylabel() for ax in fig.axes] == ["torque", "a", "b", "y"]
    # The split adds one vertical line per panel.
    assert all(len(ax.get_lines()) == 2 for ax in fig.axes)


@pytest.mark.parametrize(
    ("u", "y", "match"),
    [
        (torch.randn(100), torch.randn(99), "same number of samples"),
        (torch.randn(2, 100, 1), torch.randn(2, 100, 1), "one experiment"),
        (torch.randn(1, 1, 100, 1), torch.randn(100), "dimensions"),
        (torch.randn(0), torch.randn(0), "empty"),
    ],
)
def test_plot_io_rejects_bad_shapes(u: torch.Tensor, y: torch.Tensor, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        plot_io(u, y)


def test_plot_io_rejects_wrong_names_and_types() -> None:
    with pytest.raises(ValueError, match="one name per channel"):
        plot_io(torch.randn(50, 2), torch.randn(50), input_names=["only one"])
    with pytest.raises(TypeError, match=r"torch\.Tensor or a numpy array"):
        plot_io([1.0, 2.0], torch.randn(2))  # type: ignore[arg-type]


def test_plot_fit_panels_lines_and_error_range() -> None:
    y = torch.linspace(0.0, 1.0, 101)
    y_hat = y.clone()
    y_hat[10] -= 0.25  # error +0.25
    y_hat[20] += 0.5  # error -0.5
    fig = plot_fit(y, y_hat, title="robot arm", label="simulation")
    ax_fit, ax_err = fig.axes
    assert fig.get_suptitle() == "robot arm"
    assert len(ax_fit.get_lines()) == 2
    assert [t.get_text() for t in ax_fit.get_legend().get_texts()] == ["actual", "simulation"]
    error_line = ax_err.get_lines()[0]
    np.testing.assert_allclose(error_line.get_ydata(), (y - y_hat).numpy(), atol=1e-6)
    assert len(ax_err.texts) == 0  # in the title, where it hides no data
    assert ax_err.get_title(loc="left") == "(b) error, range [-0.5, 0.25]"


def test_plot_fit_split_annotates_train_and_test() -> None:
    y = np.zeros(100)
    y_hat = np.zeros(100)
    y_hat[5] = 1.0  # train error -1
    y_hat[70] = -2.0  # test error +2
    fig = plot_fit(y, y_hat, split=50)
    note = fig.axes[1].get_title(loc="left")
    assert "train [-1, 0]" in note and "test [0, 2]" in note
    # actual, estimate and the split line on the top panel.
    assert len(fig.axes[0].get_lines()) == 3


def test_plot_fit_survives_a_diverged_simulation() -> None:
    y = torch.randn(50)
    y_hat = y.clone()
    y_hat[40:] = float("inf")
    y_hat[:2] = float("nan")
    fig = plot_fit(y, y_hat)
    assert "12 non-finite" in fig.axes[1].get_title(loc="left")
    fig.canvas.draw()  # rendering must not raise on the gaps
    assert np.asarray(fig.canvas.buffer_rgba()).size > 0


def test_plot_fit_warmup_is_not_non_finite_and_names_label_the_axes() -> None:
    y = torch.randn(60)
    y_hat = y + 0.1
    y_hat[:3] = float("nan")  # the model's measured past: no estimate
    y_hat[50] = float("nan")  # a real gap
    fig = plot_fit(y, y_hat, split=30, warmup=3, output_name="accel")
    ax_fit, ax_err = fig.axes
    note = ax_err.get_title(loc="left")
    assert "train [-0.1, -0.1]" in note and "test [-0.1, -0.1] (1 non-finite)" in note
    assert ax_fit.get_ylabel() == "accel" and ax_err.get_ylabel() == "accel − ŷ"
    with pytest.raises(ValueError, match="warmup must lie"):
        plot_fit(y, y_hat, split=30, warmup=30)


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 - 1 and b.x0 < a.x1 - 1 and a.y0 < b.y1 - 1 and b.y0 < a.y1 - 1


def test_legends_do_not_cover_the_axes() -> None:
    y = torch.randn(200)
    fit = plot_fit(y, y + 0.1)
    alpha = plot_alpha(_history())
    for fig, ax in ((fit, fit.axes[0]), (alpha, alpha.axes[0])):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        legend = ax.get_legend() or fig.legends[0]
        box = legend.get_window_extent(renderer)
        for data_ax in fig.axes:
            assert not _overlaps(box, data_ax.get_window_extent(renderer)), fig.get_suptitle()


def _history_with_holdout() -> list[dict]:
    """The held-out J is lowest at the simulation stage's second iterate, not at its last."""
    h = _history()
    holdouts = [0.3, 0.2, 0.15, 0.14, 0.12, 0.1, 0.11]
    for rec, hold in zip(h, holdouts):
        rec["holdout"] = hold
    h[5]["alpha"] = 0.5912345678
    return h


def test_plot_alpha_title_is_the_kept_iterate_and_held_out_j_is_drawn() -> None:
    fig = plot_alpha(_history_with_holdout())
    ax, ax_cost = fig.axes
    title = ax.get_title()
    assert "kept α = 0.591235" in title and "held-out J = 0.1" in title, title
    assert "iteration 5" in title
    train, held = ax_cost.get_lines()
    np.testing.assert_allclose(held.get_ydata(), [0.3, 0.2, 0.15, 0.14, 0.12, 0.1, 0.11])
    np.testing.assert_allclose(train.get_ydata()[-1], 0.05 / 3)
    assert "mean squared error" in ax_cost.get_ylabel()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["α", "kept iterate", "J, training rows", "J, held-out rows"]
    star = ax.collections[0].get_offsets()
    np.testing.assert_allclose(star, [[5.0, 0.5912345678]])


def test_plot_alpha_reads_history_json_nulls() -> None:
    # history.json writes a J that is not finite (a diverged free run) as null
    history = _history_with_holdout()
    history[6]["cost"] = history[6]["holdout"] = None
    fig = plot_alpha(history)
    train, held = fig.axes[1].get_lines()
    assert np.isnan(train.get_ydata()[6]) and np.isnan(held.get_ydata()[6])
    assert "iteration 5" in fig.axes[0].get_title()


def test_plot_alpha_draws_the_kept_alphas_interval() -> None:
    fig = plot_alpha(_history_with_holdout(), kept_alpha=0.54, alpha_ci95=(0.5, 0.58))
    (band,) = [p for p in fig.axes[0].patches if p.get_label().startswith("95 % interval")]
    ys = band.get_path().transformed(band.get_patch_transform()).vertices[:, 1]
    assert min(ys) == pytest.approx(0.5) and max(ys) == pytest.approx(0.58)
    assert "[0.5, 0.58]" in band.get_label()
    assert not plot_alpha(_history_with_holdout()).axes[0].patches  # none without it


def test_plot_alpha_kept_alpha_given_wins() -> None:
    # The returned model is what the title states, even where the guard kept another stage.
    fig = plot_alpha(_history_with_holdout(), kept_alpha=0.54)
    assert fig.axes[0].get_title().startswith("kept α = 0.54 at iteration 2:")
    fig = plot_alpha(_history_with_holdout(), kept_alpha=0.123)
    assert fig.axes[0].get_title() == "kept α = 0.123 (not an iterate of this history)"


@pytest.mark.parametrize(
    ("y", "y_hat", "split", "match"),
    [
        (torch.randn(100, 2), torch.randn(100, 2), None, "single output channel"),
        (torch.randn(100), torch.randn(90), None, "same number of samples"),
        (torch.randn(100), torch.randn(100), 100, "split must lie"),
        (torch.randn(100), torch.randn(100), 0, "split must lie"),
    ],
)
def test_plot_fit_rejects_bad_input(
    y: torch.Tensor, y_hat: torch.Tensor, split: int | None, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        plot_fit(y, y_hat, split=split)


def test_plot_alpha_two_axes_log_cost_and_stage_marks() -> None:
    history = _history()
    history[0]["alpha"] = torch.tensor(0.5)  # 0-d tensors are fine
    fig = plot_alpha(history, title="α", true_alpha=0.6)
    assert len(fig.axes) == 2
    ax, ax_cost = fig.axes
    assert fig.get_suptitle() == "α"
    # α, the true α; one dotted line at the stage change.
    assert len(ax.get_lines()) == 3
    assert len(ax_cost.get_lines()) == 1
    assert ax_cost.get_yscale() == "log"
    assert [t.get_text().strip() for t in ax.texts] == ["prediction", "simulation"]
    # The simulation stage restarts at iteration 0; it is continued on the x axis.
    x = ax.get_lines()[0].get_xdata()
    assert list(x) == list(range(7))
    np.testing.assert_allclose(ax_cost.get_lines()[0].get_ydata()[-1], 0.05 / 3)


def test_plot_alpha_without_stages_and_with_zero_cost() -> None:
    history = [{"iteration": i, "alpha": 0.7, "cost": 0.0} for i in range(3)]
    fig = plot_alpha(history)
    ax, ax_cost = fig.axes
    assert len(ax.get_lines()) == 1 and len(ax.texts) == 0
    assert ax_cost.get_yscale() == "linear"  # log of 0 is impossible


@pytest.mark.parametrize(
    ("history", "error", "match"),
    [
        ([], ValueError, "empty"),
        ([{"iteration": 0, "alpha": 0.5}], ValueError, "cost"),
        ([{"iteration": 0, "alpha": torch.ones(2), "cost": 1.0}], ValueError, "non-scalar"),
        ({"iteration": 0, "alpha": 0.5, "cost": 1.0}, TypeError, "list of dicts"),
        ([0.5], TypeError, "must be a dict"),
    ],
)
def test_plot_alpha_rejects_bad_history(history: object, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        plot_alpha(history)  # type: ignore[arg-type]


@pytest.mark.parametrize("shape", [(120, 6), (1, 120, 6)])
def test_plot_memberships_one_line_per_rule(shape: tuple[int, ...]) -> None:
    m = torch.softmax(torch.randn(shape), dim=-1)
    fig = plot_memberships(m, title="rules", split=60)
    (ax,) = fig.axes
    assert fig.get_suptitle() == "rules"
    assert len(ax.get_lines()) == 6 + 1  # six rules and the split line
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == [f"rule {i}" for i in range(1, 7)]


def test_plot_memberships_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="m\\[:, None\\]"):
        plot_memberships(torch.rand(100))
    with pytest.raises(ValueError, match="one experiment"):
        plot_memberships(torch.rand(3, 100, 4))
    with pytest.raises(ValueError, match="one name per channel"):
        plot_memberships(torch.rand(100, 4), rule_names=["a", "b"])


def test_save_figure_writes_a_png_atomically(tmp_path) -> None:
    fig = plot_fit(torch.randn(64), torch.randn(64))
    target = tmp_path / "nested" / "dir" / "fit.png"
    out = save_figure(fig, target, dpi=50)
    assert out == target
    data = target.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 1000
    assert [p.name for p in target.parent.iterdir()] == ["fit.png"]  # no temporary left over
    # Overwriting keeps a single file, and a larger dpi makes a larger image.
    save_figure(fig, target, dpi=100)
    assert len(target.read_bytes()) > len(data)
    assert [p.name for p in target.parent.iterdir()] == ["fit.png"]


def test_save_figure_failure_leaves_the_old_file_and_no_temp(tmp_path, monkeypatch) -> None:
    fig = plot_alpha(_history())
    target = tmp_path / "alpha.png"
    save_figure(fig, target, dpi=40)
    before = target.read_bytes()

    def broken_savefig(*args: object, **kwargs: object) -> None:
        raise RuntimeError("disk full")

    monkeypatch.setattr(fig, "savefig", broken_savefig)
    with pytest.raises(RuntimeError, match="disk full"):
        save_figure(fig, target)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["alpha.png"]


def test_save_figure_rejects_bad_arguments(tmp_path) -> None:
    fig = plot_io(torch.randn(10), torch.randn(10))
    with pytest.raises(ValueError, match=r"ending in \.png"):
        save_figure(fig, tmp_path / "fit.pdf")
    with pytest.raises(ValueError, match="dpi"):
        save_figure(fig, tmp_path / "fit.png", dpi=0)
    with pytest.raises(TypeError, match="Figure"):
        save_figure("not a figure", tmp_path / "fit.png")  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def test_figures_in_threads_without_pyplot(tmp_path) -> None:
    errors: list[BaseException] = []

    def work(i: int) -> None:
        try:
            save_figure(plot_fit(torch.randn(80), torch.randn(80)), tmp_path / f"{i}.png", dpi=40)
        except BaseException as err:  # collected, re-raised in the main thread
            errors.append(err)

    pyplot = sys.modules.get("matplotlib.pyplot")  # another test module may have imported it
    managed_before = pyplot.get_fignums() if pyplot is not None else []
    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{i}.png" for i in range(4)]
    if pyplot is not None:
        assert pyplot.get_fignums() == managed_before  # none of ours is managed by pyplot


def test_importing_plots_does_not_import_pyplot() -> None:
    code = "import torchfuzzy.plots, sys; print('matplotlib.pyplot' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_log_axes_are_labelled_in_plain_text_without_mathtext() -> None:
    """The J axes label 10⁻² and 2×10⁻² on the ticks matplotlib labels, and a process that draws
    them never builds mathtext's parser (a cost a cold ``torchfuzzy demo`` paid for them alone)."""
    code = """
import sys
import matplotlib.mathtext
from torchfuzzy.plots import plot_alpha
built = []
init = matplotlib.mathtext.MathTextParser.parse
matplotlib.mathtext.MathTextParser.parse = lambda *a, **k: built.append(a[1]) or init(*a, **k)
history = [{"iteration": i, "alpha": 0.5, "cost": c, "holdout": 1.2 * c}
           for i, c in enumerate((0.07, 0.05, 0.03, 0.02))]
profile = [{"alpha": a, "holdout": 1e-3 * a, "free_run": 1e-1 * a} for a in (0.2, 0.5, 0.9)]
fig = plot_alpha(history, profile=profile)
fig.canvas.draw()
cost, prof = fig.axes[2], fig.axes[1]
major = [t.get_text() for t in cost.get_yticklabels() if t.get_text()]
minor = [t.get_text() for t in cost.yaxis.get_minorticklabels() if t.get_text()]
wide = [t.get_text() for t in prof.get_yticklabels() if t.get_text()]
print(built, major, minor, wide, sep="|")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    built, major, minor, wide = out.stdout.strip().split("|")
    assert built == "[]"
    assert eval(major) == ["10⁻²", "10⁻¹"]
    assert eval(minor) == ["2×10⁻²", "3×10⁻²", "4×10⁻²", "6×10⁻²"]
    assert eval(wide) == ["10⁻⁴", "10⁻³", "10⁻²", "10⁻¹", "10⁰"]


def test_alpha_figure_shows_both_profiles_side_by_side():
    """Issue 11: the one-step and free-run α profiles on one axis, each minimum marked, with the
    kept and the true α; a diverged free run is a gap, not a crash."""
    from torchfuzzy.plots import plot_alpha

    history = [{"iteration": i, "alpha": 0.5 + 0.05 * i, "cost": 1.0 / (i + 1), "holdout": 1.2}
               for i in range(3)]
    profile = [{"alpha": a, "fit": 1.0, "holdout": h, "free_run": f}
               for a, h, f in ((0.4, 3.0, 4.0), (0.5, 1.0, 2.0), (0.6, 2.0, 1.0), (0.7, 4.0, None))]
    fig = plot_alpha(history, true_alpha=0.6, kept_alpha=0.58, profile=profile)
    assert len(fig.axes) == 3
    ax = fig.axes[1]
    lines = {line.get_label(): line for line in ax.get_lines()}
    one_step, free = lines["held-out one-step J"], lines["held-out free-run MSE"]
    assert list(one_step.get_xdata()) == [0.4, 0.5, 0.6, 0.7]
    assert list(one_step.get_ydata()) == [3.0, 1.0, 2.0, 4.0]
    assert np.isnan(free.get_ydata()[-1])
    minima = sorted(tuple(c.get_offsets()[0]) for c in ax.collections)
    assert minima == [(0.5, 1.0), (0.6, 1.0)]
    assert "kept α = 0.58" in lines and "true α = 0.6" in lines
    assert len(plot_alpha(history).axes) == 2  # without a profile, as before


def test_a_time_column_is_the_horizontal_axis():
    """Issue 13: with the recording's time column (start, step, name) the figures use it, and the
    train/test line sits between the two samples in those units."""
    from torchfuzzy.plots import plot_fit, plot_io

    y = np.sin(np.arange(20.0))
    fig = plot_io(y, y, split=10, time=(100.0, 0.5, "time [s]"))
    ax = fig.axes[-1]
    assert ax.get_xlabel() == "time [s]"
    assert list(ax.get_lines()[0].get_xdata()[:3]) == [100.0, 100.5, 101.0]
    assert ax.get_lines()[-1].get_xdata()[0] == pytest.approx(100.0 + 0.5 * 9.5)
    fit = plot_fit(y, y, split=10, time=(0.0, 2.0, "t"))
    assert fit.axes[1].get_xlabel() == "t" and fit.axes[0].get_lines()[0].get_xdata()[-1] == 38.0
    assert plot_io(y, y).axes[-1].get_xlabel() == "k (sample)"
    with pytest.raises(ValueError, match="positive step"):
        plot_io(y, y, time=(0.0, 0.0, "t"))
