"""
The test bench's recorder names the topics it takes in the process, where ROS tools look.

The graph has no subscription of the recorder for them (that is the point of the taps);
its read-only parameter ``recorded_in_process`` lists them and says why.
"""

from helpers.ros_harness import node_argv
from preisach_ff.app import processes
import pytest
from rcl_interfaces.srv import DescribeParameters, GetParameters
from test_nodes import write_params


@pytest.mark.ros
def test_the_bench_recorder_lists_its_in_process_topics(harness, ros_process, tmp_path):
    params = write_params(tmp_path / 'p.yaml', recorder={'output': str(tmp_path / 'r.mcap')})
    bench = ros_process(node_argv('test_bench', params), name='test_bench')
    assert harness.wait_for_nodes({'/recorder'}, 120), (tmp_path / 'test_bench.log').read_text()
    response = harness.call(GetParameters, '/recorder/get_parameters',
                            GetParameters.Request(names=['recorded_in_process']))
    assert list(response.values[0].string_array_value) == ['/reference', '/commands',
                                                           '/output']
    described = harness.call(DescribeParameters, '/recorder/describe_parameters',
                             DescribeParameters.Request(names=['recorded_in_process']))
    assert described.descriptors[0].read_only
    assert 'ros2 node info' in described.descriptors[0].description
    # what ros2 node info /recorder lists: none of them (the oracle: the graph itself)
    subscribed = dict(harness.node.get_subscriber_names_and_types_by_node('recorder', '/'))
    assert not {'/reference', '/commands', '/output'} & set(subscribed), subscribed
    assert processes.stop(bench, timeout=60) == 0
