"""The demo's SNR panel: where the run resolves the SNR and where it does not, read off a known TensorBoard run."""

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

from sb3_wp.demo import learning_curve_figure, resolved_windows

STEPS = [10, 20, 30, 40, 50]
MEASURED = [0.1, -0.2, 0.05, 3.0, 0.08]
#: No standard error at step 30: a window of one update has none.
STDERR = {10: 0.02, 20: 0.5, 40: 10.0, 50: 0.01}
THEORY, N_PARAMS = 0.06, 11


@pytest.fixture
def run_dir(tmp_path):
    writer = SummaryWriter(str(tmp_path))
    for step, value in zip(STEPS, MEASURED, strict=True):
        writer.add_scalar("train/baseline", -30.0 + step / 10, step)
        writer.add_scalar("snr/measured", value, step)
        writer.add_scalar("snr/theory", THEORY, step)
        writer.add_scalar("snr/n_params", N_PARAMS, step)
        if step in STDERR:
            writer.add_scalar("snr/measured_stderr", STDERR[step], step)
    writer.close()
    return tmp_path


def test_a_window_is_resolved_where_its_band_lies_above_zero():
    stderr = np.array([STDERR.get(step, np.nan) for step in STEPS])
    np.testing.assert_array_equal(resolved_windows(np.array(MEASURED), stderr), [True, False, False, False, True])


def test_the_snr_panel_shades_the_unresolved_windows_and_scales_to_the_resolved_ones(run_dir, tmp_path):
    figure = learning_curve_figure(run_dir, tmp_path / "figure.png")
    _, snr_axes = figure.axes
    # Windows 20, 30 and 40 are not resolved: one stretch from halfway after 10 to halfway before 50.
    (shaded,) = [patch for patch in snr_axes.patches if patch.get_label().startswith("band reaches 0")]
    assert (shaded.get_x(), shaded.get_x() + shaded.get_width()) == (15.0, 45.0)
    assert shaded.get_label() == "band reaches 0: not resolved (3 of 5 windows)"
    # The axis reaches 1.5 times the largest of the theory, the random walk 1/(N - 1) and the resolved bands' tops
    # (0.1 + 0.02): the estimate 3.0 and its band of ±10 run off it.
    top = 1.5 * max(THEORY, 1 / (N_PARAMS - 1), 0.1 + 0.02, 0.08 + 0.01)
    assert snr_axes.get_yscale() == "linear"
    np.testing.assert_allclose(snr_axes.get_ylim(), (-top / 2, top), rtol=1e-6)
    measured_line = snr_axes.get_lines()[0]
    np.testing.assert_allclose(measured_line.get_ydata(), MEASURED, rtol=1e-6)
