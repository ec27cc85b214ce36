from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'k4_formation_sim'

# The scenario files, the RViz view and the Fast DDS profile live at the repository's top
# level (config/, a fixed layout); they are installed into this package's share/ so that
# get_package_share_directory('k4_formation_sim') + '/config/paper_example.yaml' finds them;
# the sweep files (config/sweeps, their base ../paper_example.yaml) beside them.
_here = os.path.dirname(os.path.abspath(__file__))
_config = sorted(glob(os.path.join(_here, '..', '..', 'config', '*.yaml'))
                 + glob(os.path.join(_here, '..', '..', 'config', '*.rviz'))
                 + glob(os.path.join(_here, '..', '..', 'config', '*.xml')))
_sweeps = sorted(glob(os.path.join(_here, '..', '..', 'config', 'sweeps', '*.yaml')))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', [os.path.relpath(f) for f in _config]),
        ('share/' + package_name + '/config/sweeps', [os.path.relpath(f) for f in _sweeps]),
    ],
    install_requires=['setuptools'],
    tests_require=['pytest'],
    zip_safe=True,
    maintainer='k4_formation developers',
    maintainer_email='dev@k4formation.org',
    description=(
        'Single-integrator simulator node for the K4 formation, '
        'centralised model runner, analysis tools.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'simulator = k4_formation_sim.sim_node:main',
            'centralized = k4_formation_sim.centralized:main',
            'analyze = k4_formation_sim.analyze:main',
            'basin_study = k4_formation_sim.basin_study:main',
            'plot_run = k4_formation_sim.plot_run:main',
            'recorder = k4_formation_sim.recorder:main',
            'sweep = k4_formation_sim.sweep:main',
            'sweep_scheduler = k4_formation_sim.sweep_cluster:scheduler_main',
            'sweep_worker = k4_formation_sim.sweep_cluster:worker_main',
        ],
    },
)
