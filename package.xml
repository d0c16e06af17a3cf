<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>preisach_ff</name>
  <version>0.2.0</version>
  <description>
    Inversion-free feedforward hysteresis compensation with a Preisach model,
    after Ruderman (ECC 2023), as ROS 2 nodes: compensator, plant simulator,
    reference generator and recorder.
  </description>
  <maintainer email="preisach_ff@example.com">preisach_ff developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>rosidl_adapter</exec_depend>
  <!-- rosbags (reading every rosbag2 bag) from PyPI through rosdep's pip key; the version is
       pinned in requirements.txt. -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- mcap and threadpoolctl have no rosdep key (ros/rosdistro rosdep/python.yaml, checked
       2026-12-22): installed from requirements.txt (PyPI); so is the tests'
       mcap-ros2-support (requirements-dev.txt). -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-mypy</test_depend>

  <export>
    <build_type>ament_python</build_type>
    <rosdoc2>rosdoc2.yaml</rosdoc2>
  </export>
</package>
