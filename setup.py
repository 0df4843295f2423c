"""
Python packaging of cage_ros (ament_python).

Built by colcon on a ROS 2 install (``setup.py develop``/``install``: executables go to
``<prefix>/lib/cage_ros``, see setup.cfg) and by ``pip install -e .`` in the project's venv
(``make setup``: console scripts in ``.venv/bin``).  Runtime dependencies are declared in
package.xml (rosdep) and pinned in requirements.lock (pip); they are not repeated here.
"""

import os

from setuptools import Extension, find_packages, setup

PACKAGE = 'cage_ros'
HERE = os.path.dirname(os.path.abspath(__file__))


def package_data_files(package, subdir):
    """Every file under ``<package>/<subdir>``, relative to the package (for package_data)."""
    root = os.path.join(HERE, package)
    found = []
    for dirpath, _dirnames, filenames in os.walk(os.path.join(root, subdir)):
        for name in filenames:
            found.append(os.path.relpath(os.path.join(dirpath, name), root))
    return sorted(found)


def share_tree(subdir):
    """
    data_files entries that install ``<subdir>/**`` into ``share/cage_ros/<subdir>``.

    A missing directory gives no entries, so launch/, config/ and rviz/ can come later.
    """
    entries = []
    for dirpath, _dirnames, filenames in sorted(os.walk(os.path.join(HERE, subdir))):
        files = [os.path.relpath(os.path.join(dirpath, f), HERE) for f in sorted(filenames)]
        if files:
            rel = os.path.relpath(dirpath, HERE)
            entries.append((os.path.join('share', PACKAGE, rel), files))
    return entries


setup(
    name=PACKAGE,
    version='0.1.0',
    description='Decide whether a robot hand cages an object (ROS 2 Jazzy).',
    license='Apache-2.0',
    maintainer='cage_ros maintainers',
    maintainer_email='cage-ros-maintainers@example.com',
    python_requires='>=3.10',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: package_data_files(PACKAGE, 'data')},
    include_package_data=False,
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        *share_tree('launch'),
        *share_tree('config'),
        *share_tree('rviz'),  # issue 8: rviz/cage.rviz
    ],
    # the compiled pose and translation tests (cage_ros/engine/clearance.py has the same in numpy)
    ext_modules=[Extension('cage_ros.engine._kernels', ['cage_ros/engine/_kernels.c'],
                           extra_compile_args=['-O3', '-std=c99'])],
    install_requires=['setuptools'],
    zip_safe=False,
    entry_points={
        'console_scripts': [
            'cage-ros = cage_ros.tools.cli:main',
            'cage_node = cage_ros.ros.node:main',
        ],
    },
)
