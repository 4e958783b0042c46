"""Cylinder renderings (closed forms) and the figures command line."""

import numpy as np
import OpenImageIO as oiio
import pytest

from gamut.figures import main as figures_main
from gamut.metric import OneOverFMetric
from gamut.reflectance import lambert
from gamut.svbrdf.render import cylinder_angles, render_comparison, render_cylinder


def test_point_light_lambert_is_albedo_times_cosine():
    albedo = np.array([0.2, 0.5, 0.8])
    curves = np.broadcast_to(lambert(albedo), (5, 3, 90, 3))
    img = render_cylinder(curves, "point", height=40)
    y = (np.arange(40) + 0.5) / 40 * 2 - 1
    expect = np.sqrt(1 - y ** 2)[:, None, None] * albedo  # pi * (a / pi) * cos(asin y)
    np.testing.assert_allclose(img, np.broadcast_to(expect, img.shape), rtol=1e-12)


def test_one_over_f_white_lambert_centre_is_one_and_rows_follow_theta():
    curves = np.broadcast_to(lambert([1.0, 1.0, 1.0]), (4, 2, 90, 3))
    m = OneOverFMetric()
    img = render_cylinder(curves, "1/f", height=64, metric=m)
    centre = img[31:33, :, 1]
    np.testing.assert_allclose(centre, 1.0, atol=0.02)  # the metric's normalisation
    assert img[0, 0, 1] < img[16, 0, 1] < img[31, 0, 1]  # darker towards the silhouette
    np.testing.assert_allclose(img[:32], img[::-1][:32], rtol=1e-12)  # symmetric about the middle


def test_cylinder_angles_map_rows_around_the_axis():
    theta, rows = cylinder_angles(4, 8)
    np.testing.assert_allclose(theta, np.abs(np.arcsin([-0.75, -0.25, 0.25, 0.75])))
    assert rows.tolist() == sorted(rows.tolist()) and rows[0] >= 0 and rows[-1] <= 7


def test_materials_change_left_to_right_only():
    a, b = lambert([0.2] * 3), lambert([0.8] * 3)
    curves = np.empty((3, 4, 90, 3))
    curves[:, :2], curves[:, 2:] = a, b
    img = render_comparison(curves, height=10)
    assert img.shape == (22, 4, 3)
    assert np.all(img[:10, 2:] > img[:10, :2])


def test_render_rejects_bad_arguments():
    curves = np.broadcast_to(lambert([0.5] * 3), (2, 2, 90, 3))
    with pytest.raises(ValueError, match="light"):
        render_cylinder(curves, "sun")
    with pytest.raises(ValueError, match="axis"):
        render_cylinder(curves, axis="diagonal")
    with pytest.raises(ValueError, match="shape"):
        render_cylinder(curves[0])


def test_figures_command_writes_pngs(tmp_path):
    assert figures_main(["--out", str(tmp_path), "--size", "8", "--figures", "9"]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["figure9.png"]
    buf = oiio.ImageBuf(str(tmp_path / "figure9.png"))
    # three cylinders side by side, ten rows (target and four methods, two lights each)
    assert buf.spec().width > 3 * 192 and buf.spec().height > 10 * 192
    assert figures_main(["--out", str(tmp_path), "--figures", "nope"]) == 2
    assert figures_main(["--out", str(tmp_path), "--size", "4"]) == 2



def test_figures_command_out_that_is_a_file_is_an_error_not_a_traceback(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("")
    assert figures_main(["--out", str(target), "--size", "8", "--figures", "9"]) == 2
    assert "cannot create the folder" in capsys.readouterr().err
