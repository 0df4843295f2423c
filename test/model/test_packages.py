"""cage_ros.model.packages: package:// and $(find) resolution as ROS does it (no ROS needed)."""

import os

from cage_ros.model.hand import Hand, HandError, PACKAGE_DIR
from cage_ros.model.packages import (
    enclosing_package,
    PackageError,
    PackageNotFound,
    PackageResolver,
    parse_package_items,
)
import pytest

TETRA_OBJ = 'v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n'
URDF = ('<robot name="r"><link name="a"><collision><geometry><mesh filename="{}"/></geometry>'
        '</collision></link></robot>')


def package(folder, name, mesh=True):
    """Return a ROS package folder: package.xml naming ``name`` and meshes/m.obj."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'package.xml').write_text("<package format='3'>\n  "
                                        f'<name>{name}</name>\n</package>\n')
    if mesh:
        (folder / 'meshes').mkdir(exist_ok=True)
        (folder / 'meshes' / 'm.obj').write_text(TETRA_OBJ)
    return folder


def resolver(**kw):
    kw.setdefault('ament_prefix_path', '')
    kw.setdefault('ros_package_path', '')
    return PackageResolver(**kw)


def test_ament_index_is_used(tmp_path):
    prefix = tmp_path / 'install'
    share = package(prefix / 'share' / 'my_hand', 'my_hand')
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / 'my_hand').write_text('')
    r = resolver(ament_prefix_path=os.pathsep.join([str(tmp_path / 'nothing'), str(prefix)]))
    assert r.find('my_hand') == share.resolve()
    # a prefix with an ament index that does not list the package: not there
    package(prefix / 'share' / 'unlisted', 'unlisted')
    with pytest.raises(PackageNotFound, match='unlisted'):
        r.find('unlisted')


def test_prefix_without_index_uses_share_folder(tmp_path):
    """Prefixes without share/ament_index (e.g. cmeel.prefix of some wheels): share/NAME."""
    prefix = tmp_path / 'prefix'
    share = package(prefix / 'share' / 'p', 'p')
    assert resolver(ament_prefix_path=str(prefix)).find('p') == share.resolve()


def test_ros_package_path_is_crawled(tmp_path):
    ws = tmp_path / 'ws'
    deep = package(ws / 'src' / 'group' / 'hand_description', 'hand_description')
    package(ws / 'src' / 'other', 'other')
    inner = package(ws / 'src' / 'other' / 'inside',
                    'inside')  # packages are not searched inside packages
    r = resolver(ros_package_path=os.pathsep.join([str(tmp_path / 'missing'), str(ws)]))
    assert r.find('hand_description') == deep.resolve()
    assert r.find('other') == (ws / 'src' / 'other').resolve()
    with pytest.raises(PackageNotFound):
        r.find('inside')
    # an entry that is itself the package
    assert resolver(ros_package_path=str(inner)).find('inside') == inner.resolve()


def test_explicit_folders_come_first_and_are_relative_to_base_dir(tmp_path):
    prefix = tmp_path / 'prefix'
    package(prefix / 'share' / 'p', 'p')
    mine = package(tmp_path / 'scene' / 'mine', 'p')
    r = resolver(explicit={'p': 'mine'}, base_dir=tmp_path / 'scene',
                 ament_prefix_path=str(prefix))
    assert r.find('p') == mine.resolve()
    over = package(tmp_path / 'cli', 'p')
    assert r.with_explicit({'p': str(over)}).find('p') == over.resolve()
    with pytest.raises(PackageError, match='not a folder'):
        resolver(explicit={'q': str(tmp_path / 'absent')}).find('q')


def test_not_found_names_every_place_searched(tmp_path):
    r = resolver(explicit={'a': str(tmp_path)}, ament_prefix_path=str(tmp_path / 'pre'),
                 ros_package_path=str(tmp_path / 'rpp'))
    with pytest.raises(PackageNotFound) as e:
        r.find('sr_description')
    msg = str(e.value)
    assert '\n' not in msg
    for part in ('sr_description', 'explicit packages: a',
                 f"{tmp_path / 'pre'}/share/sr_description",
                 f"ROS_PACKAGE_PATH: {tmp_path / 'rpp'}", '--package sr_description=DIR'):
        assert part in msg, part
    assert 'AMENT_PREFIX_PATH: unset' in str(pytest.raises(PackageNotFound, resolver().find,
                                                           'x').value)


def test_cage_ros_is_this_package():
    assert resolver().find('cage_ros') == PACKAGE_DIR


@pytest.mark.parametrize('items,message', [
    ('a', 'must be NAME=DIR'), ('a=', 'must be NAME=DIR'), ('=x', 'not a ROS package name'),
    ('a/b=x', 'not a ROS package name'), ('a=x a=y', 'given twice'),
])
def test_package_items_errors(items, message):
    with pytest.raises(PackageError, match=message):
        parse_package_items(items)


def test_package_items():
    assert parse_package_items('a=/x, b=rel/y') == {'a': '/x', 'b': 'rel/y'}
    assert parse_package_items(['example-robot-data=/z']) == {'example-robot-data': '/z'}
    assert parse_package_items('') == {}


def test_enclosing_package(tmp_path):
    pkg = package(tmp_path / 'hand_description', 'hand_description')
    (pkg / 'urdf').mkdir()
    assert enclosing_package(pkg / 'urdf' / 'hand.urdf') == pkg.resolve()
    assert enclosing_package(tmp_path / 'elsewhere.urdf') is None


def test_hand_meshes_through_the_resolver(tmp_path):
    prefix = tmp_path / 'install'
    pkg = package(prefix / 'share' / 'my_hand', 'my_hand')
    r = resolver(ament_prefix_path=str(prefix))
    hand = Hand.from_urdf(URDF.format('package://my_hand/meshes/m.obj'), package_dirs=r)
    assert len(hand.geometry().pieces) == 1
    # a URDF inside a package may reach ../meshes; outside the package it may not
    (pkg / 'urdf').mkdir()
    (pkg / 'urdf' / 'h.urdf').write_text(URDF.format('../meshes/m.obj'))
    assert len(Hand.from_urdf(pkg / 'urdf' / 'h.urdf', package_dirs=r).geometry().pieces) == 1
    (tmp_path / 'secret.obj').write_text(TETRA_OBJ)
    (pkg / 'urdf' / 'h.urdf').write_text(URDF.format('../../../../secret.obj'))
    with pytest.raises(HandError, match='outside the allowed folders'):
        Hand.from_urdf(pkg / 'urdf' / 'h.urdf', package_dirs=r)
    # package:// may not climb out of its package either, nor through a symbolic link
    with pytest.raises(HandError, match='outside the allowed folders'):
        Hand.from_urdf(URDF.format('package://my_hand/../../../secret.obj'), package_dirs=r)
    (pkg / 'meshes' / 'link.obj').symlink_to(tmp_path / 'secret.obj')
    with pytest.raises(HandError, match='outside the allowed folders'):
        Hand.from_urdf(URDF.format('package://my_hand/meshes/link.obj'), package_dirs=r)
    # a folder or a device is not a mesh
    with pytest.raises(HandError, match='a directory'):
        Hand.from_urdf(URDF.format('package://my_hand/meshes'), package_dirs=r)
    # an unknown package: the message names the mesh and the places searched
    with pytest.raises(HandError) as e:
        Hand.from_urdf(URDF.format('package://sr_description/meshes/palm.stl'), package_dirs=r)
    assert 'package://sr_description/meshes/palm.stl' in str(e.value)
    assert f'{prefix}/share/sr_description' in str(e.value)


def test_device_file_is_refused(tmp_path):
    pkg = package(tmp_path / 'p', 'p', mesh=False)
    (pkg / 'dev.stl').symlink_to('/dev/zero')
    with pytest.raises(HandError):
        Hand.from_urdf(URDF.format('package://p/dev.stl'),
                       package_dirs=resolver(explicit={'p': str(pkg)}))
