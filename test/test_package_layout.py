"""Checks on the package manifest and an rclpy-free import of preisach_ff."""

import os
import subprocess
import sys
import xml.etree.ElementTree as ET

from lint_paths import REPO_ROOT

BLOCK_RCLPY = """
import sys


class _Block:
    def find_spec(self, name, path=None, target=None):
        if name == 'rclpy' or name.startswith('rclpy.'):
            raise ImportError('rclpy is blocked in this test')
        return None


sys.meta_path.insert(0, _Block())
import preisach_ff
print(preisach_ff.__version__)
"""


def test_package_xml_format3():
    root = ET.parse(os.path.join(REPO_ROOT, 'package.xml')).getroot()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == 'preisach_ff'
    assert root.findtext('version') == '0.1.0'
    assert root.findtext('license') == 'Apache-2.0'
    assert root.find('maintainer').get('email')
    exec_deps = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'std_msgs', 'sensor_msgs', 'std_srvs', 'diagnostic_msgs',
            'python3-numpy', 'python3-yaml'} <= exec_deps
    assert root.find('export').findtext('build_type') == 'ament_python'


def test_package_xml_catkin_pkg():
    from catkin_pkg.package import parse_package
    pkg = parse_package(os.path.join(REPO_ROOT, 'package.xml'))
    pkg.validate()
    assert pkg.name == 'preisach_ff'
    assert pkg.package_format == 3


def test_import_without_rclpy():
    out = subprocess.run(
        [sys.executable, '-c', BLOCK_RCLPY], cwd=REPO_ROOT,
        capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '0.1.0'


def test_ament_resource_marker():
    assert os.path.isfile(os.path.join(REPO_ROOT, 'resource', 'preisach_ff'))
