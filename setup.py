"""ament_python build of piezo_force_control (colcon build / ros2 run layout)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'piezo_force_control'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'tools']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='piezo_force_control developers',
    maintainer_email='piezo-force-control@example.org',
    description='Simulation, identification and H-infinity force control of piezo cantilevers.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'cantilever = piezo_force_control.nodes.cantilever:main',
            'finger = piezo_force_control.nodes.finger:main',
            'controller = piezo_force_control.nodes.controller:main',
            'identifier = piezo_force_control.nodes.identifier:main',
            'recorder = piezo_force_control.nodes.recorder:main',
            'echo = piezo_force_control.nodes.echo:main',
            'orchestrator = piezo_force_control.nodes.orchestrator:main',
            'piezo-force = piezo_force_control.cli:main',
        ],
    },
)
