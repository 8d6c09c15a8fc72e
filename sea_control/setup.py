import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'sea_control'

# colcon runs setup.py from this directory; make relative paths safe anyway.
os.chdir(os.path.dirname(os.path.abspath(__file__)))


def config_data_files():
    """The repo's top-level config/ tree, reached through the relative symlink
    sea_control/config -> ../config, installed to share/sea_control/config/...
    (YAML parameter files, config/scenarios/*.yaml, the DBC and EDS files, the Fast DDS
    profile and the SROS2 policy)."""
    entries = []
    for root, dirs, _files in os.walk('config', followlinks=True):
        dirs.sort()
        files = sorted(
            f for pattern in ('*.yaml', '*.yml', '*.dbc', '*.eds', '*.xml')
            for f in glob(os.path.join(root, pattern))
            if os.path.isfile(f)
        )
        if files:
            entries.append((os.path.join('share', package_name, root), files))
    return entries


setup(
    name=package_name,
    version='0.2.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ] + config_data_files(),
    install_requires=['setuptools'],
    tests_require=['pytest'],
    zip_safe=True,
    maintainer='SEA force-control team',
    maintainer_email='sea@example.com',
    description='Force control of series elastic actuators (MPC/PID + DOB), reference generator, CAN driver, recording.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller = sea_control.nodes.entry:controller',
            'dob = sea_control.nodes.entry:dob',
            'can_driver = sea_control.nodes.entry:can_driver',
            'reference = sea_control.nodes.entry:reference',
            'score = sea_control.recording.score:main',
            'replay = sea_control.recording.replay:main',
            'recorder = sea_control.nodes.entry:recorder',
            'group = sea_control.nodes.entry:group',
            'sysid = sea_control.sysid.cli:main',
            'sysid_excite = sea_control.sysid.excite:main',
        ],
    },
)
