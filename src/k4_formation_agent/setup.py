from setuptools import find_packages, setup

package_name = 'k4_formation_agent'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    tests_require=['pytest'],
    zip_safe=True,
    maintainer='k4_formation developers',
    maintainer_email='dev@k4formation.org',
    description=(
        'K4 formation agent node (one process per agent) and the pure '
        'numpy core: geometry, control laws, model, configuration.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'agent = k4_formation_agent.agent_node:main',
            'check_config = k4_formation_agent.check_config:main',
            'pose_bridge = k4_formation_agent.pose_bridge:main',
        ],
    },
)
