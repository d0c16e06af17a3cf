"""
The recorder names what a user needs where they look: its in-process topics, the user's files.

In the test bench the graph has no subscription of the recorder for the topics it takes
in the process (that is the point of the taps); its read-only parameter
``recorded_in_process`` lists them and says why.  A launch with ``model:=`` hands it a
scratch parameters file of config and model; the recording names the user's files.
"""

import time

from helpers.parameters import write_params
from helpers.ros_harness import node_argv
from preisach_ff.app import processes
import pytest
from rcl_interfaces.srv import DescribeParameters, GetParameters
import yaml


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


@pytest.mark.ros
def test_the_recording_names_the_users_files_not_the_launchs_scratch_file(ros_process,
                                                                          tmp_path):
    """What ``closed_loop.launch.py model:=`` gives the recorder, read back by mcap."""
    from mcap.reader import make_reader
    from preisach_ff.app import launch_support
    from preisach_ff.experiment import contract
    config = write_params(tmp_path / 'loop.yaml')
    model = tmp_path / 'identified.yaml'
    model.write_text(yaml.safe_dump({'compensator': {'ros__parameters': {
        'channels': ['actuator'], 'mesh': 40}}}))
    checked = launch_support.check_closed_loop(str(config), 'true',
                                               str(tmp_path / 'run.mcap'), str(model))
    files = launch_support.bench_parameters(checked)
    recorder = ros_process(node_argv('recorder_node', files[0], '--params-file', files[1]),
                           name='recorder')
    log = tmp_path / 'recorder.log'
    end = time.monotonic() + 120
    while 'recording to' not in log.read_text() and time.monotonic() < end:
        assert recorder.poll() is None, log.read_text()
        time.sleep(0.2)
    assert processes.stop(recorder, timeout=60) == 0
    checked.scratch.remove()
    with open(tmp_path / 'run.mcap', 'rb') as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    record = metadata[contract.METADATA_NAME]
    assert (record['config_path'], record['model_path']) == (str(config), str(model))
    assert 'mesh: 40' in record['config_yaml']           # what ran: config and model
