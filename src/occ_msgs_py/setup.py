"""colcon (ament_python) build of ``occ_msgs_py``; see the README's "ROS 2 workspace".

The Python package is this directory itself (``package_dir``), so the repository's
``pyproject.toml`` installs the same sources for the pip route; setuptools leaves this script
out of the package it builds.
"""

from setuptools import find_packages, setup

PACKAGE = 'occ_msgs_py'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=[PACKAGE] + [f'{PACKAGE}.{sub}' for sub in find_packages(exclude=['resource'])],
    package_dir={PACKAGE: '.'},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    description=('Interface contract of the occupancy-grid motion-capture pipeline: topics, camera '
                 'model, rig files, message conversions, node helpers.'),
    license='Apache-2.0',
    entry_points={'console_scripts': [
    ]},
)
