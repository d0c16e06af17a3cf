"""
Messages compared field by field: an ``mcap_ros2``-decoded message against its rclpy original.

Shared by the recording tests (``test_recording``, ``test_recorder_node``).
"""

import array


def _plain(value):
    """Return rclpy's value as mcap_ros2 decodes it (``byte`` fields: int, not bytes)."""
    return value[0] if isinstance(value, bytes) and len(value) == 1 else value


def assert_same(decoded, original, where='msg'):
    """Compare an mcap_ros2-decoded message with the rclpy original, field by field."""
    for name in original.get_fields_and_field_types():
        want, got = getattr(original, name), getattr(decoded, name)
        if hasattr(want, 'get_fields_and_field_types'):
            assert_same(got, want, f'{where}.{name}')
        elif isinstance(want, (list, tuple, array.array)) or hasattr(want, 'tolist'):
            want = list(want)
            assert len(got) == len(want), f'{where}.{name}'
            for k, (g, w) in enumerate(zip(got, want)):
                if hasattr(w, 'get_fields_and_field_types'):
                    assert_same(g, w, f'{where}.{name}[{k}]')
                else:
                    assert g == _plain(w), f'{where}.{name}[{k}]'
        else:
            assert got == _plain(want), f'{where}.{name}'
