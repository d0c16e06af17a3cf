"""Setup script for the preisach_ff ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'preisach_ff'

setup(
    name=package_name,
    version='0.2.0',
    packages=find_packages(include=[package_name, f'{package_name}.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.npy')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config/plotjuggler', glob('config/plotjuggler/*.xml')),
        ('share/' + package_name + '/config/foxglove', glob('config/foxglove/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='preisach_ff developers',
    maintainer_email='preisach_ff@example.com',
    description=(
        'Inversion-free feedforward hysteresis compensation with a Preisach model '
        '(after Ruderman, ECC 2023).'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'preisach-ff = preisach_ff.app.cli:main',
            'compensator = preisach_ff.ros.compensator_node:main',
            'managed_compensator = preisach_ff.ros.managed_compensator:main',
            'plant_simulator = preisach_ff.ros.plant_simulator_node:main',
            'reference_generator = preisach_ff.ros.reference_generator_node:main',
            'recorder = preisach_ff.ros.recorder_node:main',
            'test_bench = preisach_ff.ros.test_bench:main',
            'online_identifier = preisach_ff.ros.online_identifier_node:main',
        ],
    },
)
