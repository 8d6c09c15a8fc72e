import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'sea_sim'

# colcon runs setup.py from this directory; make relative paths safe anyway.
os.chdir(os.path.dirname(os.path.abspath(__file__)))

setup(
    name=package_name,
    version='0.2.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    tests_require=['pytest'],
    zip_safe=True,
    maintainer='SEA force-control team',
    maintainer_email='sea@example.com',
    description='SEA plant simulation, bringup of the simulated graph, simulated CAN module, Table 3 runs and benches.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'plant = sea_sim.sim.nodes.entry:plant',
            'bringup = sea_sim.sim.bringup:main',
            'score_table = sea_sim.paper.score_table:main',
            'can_module = sea_sim.sim.can_module:main',
            'table3 = sea_sim.paper.table3:main',
            'sweep = sea_sim.analysis.sweep:main',
            'frequency = sea_sim.analysis.frequency:main',
            'tuning = sea_sim.analysis.tuning:main',
        ],
    },
)
