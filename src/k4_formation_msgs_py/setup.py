from setuptools import find_packages, setup

package_name = 'k4_formation_msgs_py'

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
        'Contract of k4_formation: topic names, QoS profiles and numpy '
        '<-> message conversions (common_interfaces only).'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)
