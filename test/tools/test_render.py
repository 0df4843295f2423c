"""
`cage-ros render`.

The pictures of the paper's cubes, the slice mode, and the errors users see.
"""

import matplotlib

matplotlib.use('Agg')

from cage_ros.model.scene import load_scene  # noqa: E402, I100
from cage_ros.tools import render  # noqa: E402
from cage_ros.tools.cli import EXAMPLES, main  # noqa: E402
from cage_ros.tools.common import run_scene  # noqa: E402
import matplotlib.image as mpimg  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

CUBE20 = EXAMPLES / 'paper_cube_20mm.yaml'
CUBE15 = EXAMPLES / 'paper_cube_15mm.yaml'
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def assert_picture(path, min_width=500, min_height=400):
    """Check a real PNG of sensible size with something drawn on it (not one flat colour)."""
    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(str(path))
    height, width = img.shape[:2]
    assert width >= min_width and height >= min_height, img.shape
    assert width <= 4000 and height <= 4000, img.shape
    rgb = img[..., :3].reshape(-1, 3)
    assert float(rgb.std()) > 0.02, 'the picture is (nearly) one colour'
    return img


def colour_fraction(img, rgb_hex, tol=0.06):
    """Fraction of pixels within ``tol`` of the colour ``rgb_hex`` ('#rrggbb')."""
    target = np.array([int(rgb_hex[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    px = img[..., :3].reshape(-1, 3)
    return float(np.mean(np.all(np.abs(px - target) < tol, axis=1)))


@pytest.mark.parametrize('scene,verdict', [(CUBE20, 'CAGED'), (CUBE15, 'ESCAPES')])
def test_render_the_paper_cubes(tmp_path, capsys, scene, verdict):
    out = tmp_path / f'{scene.stem}.png'
    assert main(['render', str(scene), '-o', str(out), '--quiet']) == 0
    assert f'{verdict} (certified): wrote {out}' in capsys.readouterr().out
    img = assert_picture(out, min_width=1200)
    assert img.shape[1] > 2 * img.shape[0], 'three viewpoints side by side'
    # the hand (dark blue) and the object (red) are drawn in every picture
    assert colour_fraction(img, render.HAND_COLOUR) > 0.002
    assert colour_fraction(img, render.OBJECT_COLOUR) > 0.0005
    # the escape path (orange) only where the object escapes
    path_px = colour_fraction(img, render.PATH_COLOUR)
    if verdict == 'ESCAPES':
        assert path_px > 0.0005
    else:
        assert path_px < 0.0001


def test_render_scene_api_draws_caged_region(tmp_path):
    """The library call: the caged region is the result's voxels; the title has the verdict."""
    scene, result = run_scene(CUBE20)
    assert result.verdict.name == 'CAGED' and result.caged_voxels is not None
    out = render.render_scene(scene, result, tmp_path / 'c20.png')
    assert_picture(out)


def test_object_wireframe_is_a_box_not_triangles():
    """A box outline has its 12 edges (no triangulation diagonals), at the given pose."""
    scene = load_scene(CUBE20)
    edges = render.object_edges(scene.obj, scene.position, scene.orientation)
    assert len(edges) == 12
    lengths = sorted(float(np.linalg.norm(b - a)) for a, b in edges)
    assert lengths == pytest.approx([0.020] * 12)
    centre = np.mean([np.mean([a, b], axis=0) for a, b in edges], axis=0)
    assert centre == pytest.approx(scene.position)
    lines, _solids = render.hand_segments(scene.geometry())
    assert len(lines) == 32  # the paper hand's eight fingers, four links each


@pytest.mark.parametrize('scene,several', [(CUBE20, True), (CUBE15, False)])
def test_slice_components(scene, several):
    """
    The 20 mm cube's start component is enclosed, the 15 mm cube's is not.

    At the start orientation the 20 mm cube's start component is enclosed (a second,
    separate component in the cut); the 15 mm cube's reaches the box boundary.
    """
    s = load_scene(scene)
    grid, blocked, labels, k, start_label, start_escapes = render.slice_labels(s, 0.015)
    assert blocked.shape == labels.shape == grid.shape[:2]
    assert np.all((labels == 0) == blocked)
    assert start_label and start_label > 0
    assert start_escapes is (not several)
    assert (len(np.unique(labels[labels > 0])) >= 2) is several


def test_render_slice_cli(tmp_path, capsys):
    out = tmp_path / 'slice.png'
    assert main(['render', str(CUBE20), '-o', str(out), '--slice', 'z=0.015', '--quiet']) == 0
    assert 'CAGED' in capsys.readouterr().out
    img = assert_picture(out)
    # grey blocked voxels and at least two component colours (tab10 blue and orange)
    assert colour_fraction(img, '#8c8c8c', tol=0.03) > 0.05
    assert colour_fraction(img, '#1f77b4') > 0.05 and colour_fraction(img, '#ff7f0e') > 0.002


@pytest.mark.parametrize('spec', ['0.015', 'x=0.01', 'z=', 'z=abc', 'z=nan', 'z=5.0'])
def test_bad_slice_exits_2(tmp_path, capsys, spec):
    out = tmp_path / 'bad.png'
    assert main(['render', str(CUBE20), '-o', str(out), '--slice', spec, '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.startswith('cage-ros render: error:') and 'slice' in err
    assert not out.exists()


def test_bad_scene_exits_2(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('object: {type: box, dimensions: [0.02, 0.02]}\npose: {position: [0, 0, '
                   '0.015]}\n')
    out = tmp_path / 'bad.png'
    assert main(['render', str(bad), '-o', str(out)]) == 2
    assert 'object' in capsys.readouterr().err
    assert main(['render', str(tmp_path / 'missing.yaml'), '-o', str(out)]) == 2
    assert 'not found' in capsys.readouterr().err
    assert not out.exists()


def test_missing_output_directory_exits_2(tmp_path, capsys):
    out = tmp_path / 'no' / 'such' / 'dir.png'
    assert main(['render', str(CUBE15), '-o', str(out), '--quiet', '--mode', 'nominal']) == 2
    assert 'output directory' in capsys.readouterr().err


def test_output_is_required(capsys):
    with pytest.raises(SystemExit) as exc:
        main(['render', str(CUBE20)])
    assert exc.value.code == 2


def test_importing_cli_does_not_pick_a_backend():
    """`render` selects Agg inside its functions; importing the CLI draws nothing."""
    import subprocess
    import sys

    code = ('import sys, cage_ros.tools.cli; cage_ros.tools.cli.build_parser(); '
            "print('matplotlib.pyplot' in sys.modules)")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'False'


@pytest.mark.parametrize('kind,dims',
                         [('sphere', [0.01]), ('cylinder', [0.02, 0.008]),
                          ('cone', [0.02, 0.008])])
def test_other_primitives_render(tmp_path, kind, dims):
    """Round objects draw too (coarse nominal grid: fast)."""
    scene = tmp_path / f'{kind}.yaml'
    scene.write_text(f'object: {{type: {kind}, dimensions: {dims}}}\n'
                     'pose: {position: [0.0, 0.0, 0.015]}\n'
                     'grid: {voxel_size: 0.002, box_size: 0.1, orientations: 72}\nmode: nominal\n')
    out = tmp_path / f'{kind}.png'
    assert main(['render', str(scene), '-o', str(out), '--quiet']) == 0
    assert_picture(out)
    s = load_scene(scene)
    edges = render.object_edges(s.obj, s.position, s.orientation)
    pts = np.concatenate([np.stack(e) for e in edges])
    reach = np.linalg.norm(pts - s.position, axis=1).max()
    assert reach == pytest.approx(s.obj.circumradius, rel=0.1)
