from setuptools import find_packages, setup

package_name = 'k4_formation_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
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
        ],
    },
)
