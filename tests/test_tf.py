"""/tf and /tf_static of output.mcap (CDR through rosbags' type store) and of the live nodes
(tf2_msgs): poses that add up, the same bytes from both."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from blob_tracker.robot_model import link_poses
from occ_msgs_py import camera as cam
from occ_msgs_py import tf as live_tf
from occ_tools.bagio import typestore
from occ_tools.pipeline.tf import TF_TYPE, camera_transforms, skeleton_transforms, tf_message_cdr
from skeleton_ik.model import load_model
from skeleton_ik.pose import Pose


def test_tf_message_round_trips_through_the_type_store():
    R = Rotation.from_euler('xyz', [0.1, -0.4, 2.0]).as_matrix()
    data = tf_message_cdr([('world', 'a', [1.0, 2.0, 3.0], R), ('a', 'b', [0, 0, 0.5], np.eye(3))],
                          5_250_000_001)
    msg = typestore().deserialize_cdr(data, TF_TYPE)
    assert [t.child_frame_id for t in msg.transforms] == ['a', 'b']
    first = msg.transforms[0]
    assert first.header.frame_id == 'world'
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (5, 250_000_001)
    q = first.transform.rotation
    np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), R,
                               atol=1e-12)
    v = first.transform.translation
    assert (v.x, v.y, v.z) == (1.0, 2.0, 3.0)


def test_skeleton_transforms_are_the_links_in_the_world():
    model = load_model()
    rng = np.random.default_rng(0)
    pose = Pose(root_translation=[0.3, -0.2, 0.95], root_rotation=np.eye(3),
                angles=rng.uniform(model.limits[:, 0], model.limits[:, 1]),
                joint_names=model.joint_names)
    links = link_poses(model, pose)
    tfs = skeleton_transforms(model, pose)
    assert {child for _, child, _, _ in tfs} == set(links)
    assert {parent for parent, _, _, _ in tfs} == {'world'}
    for _, child, t, R in tfs:
        np.testing.assert_array_equal(t, links[child][0])
        np.testing.assert_array_equal(R, links[child][1])


def test_camera_frames_sit_at_the_centre_and_look_along_z():
    c = cam.look_at([3.0, 0.0, 2.0], [0.0, 0.0, 1.0], cam.intrinsics(500, 500, 320, 240),
                    640, 480)
    ((parent, child, t, R),) = camera_transforms({2: c})
    assert (parent, child) == ('world', 'cam2_optical')
    np.testing.assert_allclose(t, [3.0, 0.0, 2.0], atol=1e-12)
    view = np.array([-3.0, 0.0, -1.0]) / np.sqrt(10.0)
    np.testing.assert_allclose(R @ [0, 0, 1], view, atol=1e-12)     # optical z: forward
    # a world point in front of the camera, mapped by the frame's inverse, is the camera's
    p = np.array([0.5, 0.2, 1.1])
    np.testing.assert_allclose(R.T @ (p - t), c.world2cam_R @ p + c.world2cam_t, atol=1e-12)


# -- live /tf, /tf_static (tf2_msgs built by make install) ------------------------------------
needs_tf2 = pytest.mark.skipif(live_tf.TFMessage is None, reason=live_tf.UNAVAILABLE)


@needs_tf2
def test_live_tf_message_is_the_recorders_cdr():
    """The nodes' TFMessage (rclpy's generated type, Fast CDR) and output.mcap's (rosbags'
    type store) are the same CDR: each library reads the other's bytes back to the same
    transforms (the bytes themselves may differ in alignment padding, which Fast CDR leaves
    as it finds it)."""
    from rclpy.serialization import deserialize_message, serialize_message

    R = Rotation.from_euler('xyz', [0.1, -0.4, 2.0]).as_matrix()
    transforms = [('world', 'a', [1.0, 2.0, 3.0], R), ('a', 'b', [0, 0, 0.5], np.eye(3))]
    ours = serialize_message(live_tf.transforms_message(transforms, 5_250_000_001))
    recorder = tf_message_cdr(transforms, 5_250_000_001)
    assert len(ours) == len(recorder)

    def fields(ts):
        v, q, st = ts.transform.translation, ts.transform.rotation, ts.header.stamp
        return (ts.header.frame_id, ts.child_frame_id, st.sec, st.nanosec,
                v.x, v.y, v.z, q.x, q.y, q.z, q.w)

    by_rosbags = typestore().deserialize_cdr(ours, TF_TYPE)
    by_rclpy = deserialize_message(recorder, live_tf.TFMessage)
    assert [fields(t) for t in by_rosbags.transforms] == [
        fields(t) for t in by_rclpy.transforms]
    assert [fields(t)[:4] for t in by_rclpy.transforms] == [
        ('world', 'a', 5, 250_000_001), ('a', 'b', 5, 250_000_001)]
    assert live_tf.transforms_message([], 0).transforms == []


@needs_tf2
def test_live_tf_refuses_what_is_not_a_transform():
    with pytest.raises(ValueError, match='orthonormal'):
        live_tf.transforms_message([('world', 'a', [0, 0, 0], 2 * np.eye(3))], 0)
    with pytest.raises(ValueError, match='finite'):
        live_tf.transforms_message([('world', 'a', [np.nan, 0, 0], np.eye(3))], 0)
    with pytest.raises(ValueError, match=r'\(3, 3\)'):
        live_tf.transforms_message([('world', 'a', [0, 0, 0], np.eye(2))], 0)


def test_without_tf2_msgs_the_reason_says_how_to_get_it():
    if live_tf.TFMessage is None:
        assert 'tools/build-tf2-msgs' in live_tf.UNAVAILABLE
        with pytest.raises(RuntimeError, match='tf2_msgs'):
            live_tf.transforms_message([], 0)
    else:
        assert live_tf.UNAVAILABLE == ''


# -- /tf_static read back: StaticTransforms ------------------------------------------------------
def _T(t, R):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_static_transforms_compose_a_chain_both_ways_and_through_a_common_ancestor():
    rng = np.random.default_rng(4)
    poses = {('world', 'rig'): ([1.0, 2.0, 0.0], Rotation.random(random_state=1).as_matrix()),
             ('rig', 'cam_link'): ([0.0, 0.5, 2.0], Rotation.random(random_state=2).as_matrix()),
             ('cam_link', 'cam_optical'): ([0.0, 0.0, 0.0], Rotation.from_euler(
                 'xyz', [-np.pi / 2, 0, -np.pi / 2]).as_matrix()),
             ('rig', 'other'): ([-1.0, 0.0, 0.3], Rotation.random(random_state=3).as_matrix())}
    buf = live_tf.StaticTransforms()
    for (parent, child), (t, R) in poses.items():
        buf.add(parent, child, t, R)
    T = {k: _T(*v) for k, v in poses.items()}
    expect = T['world', 'rig'] @ T['rig', 'cam_link'] @ T['cam_link', 'cam_optical']
    p = rng.normal(size=3)
    t, R = buf.lookup('world', 'cam_optical')
    np.testing.assert_allclose(R @ p + t, (expect @ [*p, 1])[:3], atol=1e-12)
    t, R = buf.lookup('cam_optical', 'world')           # the inverse
    np.testing.assert_allclose(R @ (expect @ [*p, 1])[:3] + t, p, atol=1e-12)
    t, R = buf.lookup('other', 'cam_link')              # siblings under rig
    expect = np.linalg.inv(T['rig', 'other']) @ T['rig', 'cam_link']
    np.testing.assert_allclose(R @ p + t, (expect @ [*p, 1])[:3], atol=1e-12)
    assert buf.lookup('rig', 'rig')[0].tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(LookupError, match="joins 'cam9' to 'world'.*cam_optical"):
        buf.lookup('world', 'cam9')
    buf.add('cam_optical', 'world', [0, 0, 0], np.eye(3))      # world now has a parent: a loop
    with pytest.raises(LookupError, match='loop'):
        buf.lookup('world', 'cam_optical')
    with pytest.raises(ValueError, match='two different frames'):
        buf.add('a', 'a', [0, 0, 0], np.eye(3))


@needs_tf2
def test_static_transforms_read_a_tf_message_and_name_the_bad_transforms():
    R = Rotation.from_euler('z', 0.3).as_matrix()
    msg = live_tf.transforms_message([('world', 'a', [1.0, 0, 0], R),
                                      ('world', 'b', [0, 1.0, 0], np.eye(3)),
                                      ('world', 'c', [0, 0, 1.0], np.eye(3))], 7)
    msg.transforms[1].transform.rotation.w = 0.0          # a zero quaternion
    msg.transforms[2].transform.translation.x = float('inf')
    buf = live_tf.StaticTransforms()
    problems = buf.add_message(msg)
    assert len(problems) == 2
    assert "'world' -> 'b'" in problems[0] and 'not a rotation' in problems[0]
    assert "'world' -> 'c'" in problems[1] and 'not finite' in problems[1]
    t, R_back = buf.lookup('world', 'a')
    np.testing.assert_allclose(t, [1.0, 0, 0])
    np.testing.assert_allclose(R_back, R, atol=1e-12)
    assert buf.frames == {'world', 'a'}


@pytest.mark.parametrize('names', [('world', 'a'), ('w', 'abc'), ('world', 'left_forearm_link'),
                                   ('', 'xyz1'), ('wo', 'a')])
def test_tf_message_cdr_is_the_type_stores_bytes(names):
    """The recorder writes TFMessage CDR itself (no rosbags message objects per frame): byte
    for byte what rosbags' serialize_cdr writes, frame names of every length modulo 4 (the
    string padding and the float64 alignment that follows), no transforms at all included."""
    store = typestore()
    types = store.types
    rng = np.random.default_rng(len(names[1]))
    transforms = [(names[0], names[1] + str(k) * k, rng.normal(size=3),
                   Rotation.from_rotvec(rng.normal(size=3)).as_matrix()) for k in range(4)]
    for items, stamp in ((transforms, 7_000_000_123), ([], 0)):
        msgs = []
        for parent, child, t, R in items:
            x, y, z, w = Rotation.from_matrix(R).as_quat()
            msgs.append(types['geometry_msgs/msg/TransformStamped'](
                header=types['std_msgs/msg/Header'](
                    stamp=types['builtin_interfaces/msg/Time'](sec=stamp // 10**9,
                                                               nanosec=stamp % 10**9),
                    frame_id=parent),
                child_frame_id=child,
                transform=types['geometry_msgs/msg/Transform'](
                    translation=types['geometry_msgs/msg/Vector3'](x=t[0], y=t[1], z=t[2]),
                    rotation=types['geometry_msgs/msg/Quaternion'](x=x, y=y, z=z, w=w))))
        expected = bytes(store.serialize_cdr(types[TF_TYPE](transforms=msgs), TF_TYPE))
        assert tf_message_cdr(items, stamp) == expected


def test_tf_message_cdr_refuses_a_negative_stamp():
    with pytest.raises(ValueError, match='>= 0'):
        tf_message_cdr([], -1)


def test_tf_message_cdr_reads_back_in_rclpy_as_transforms_message_and_checks_the_same():
    """The tracker publishes tf_message_cdr's bytes raw: rclpy reads them as the message
    transforms_message builds, and both refuse what is not a rotation."""
    from rclpy.serialization import deserialize_message, serialize_message

    from occ_msgs_py import tf

    if tf.TFMessage is None:
        pytest.skip(tf.UNAVAILABLE)
    R = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    items = [('world', 'pelvis', [0.1, 0.2, 0.9], R), ('pelvis', 'ab', [0.0, 0.0, 0.1], R.T)]
    expected = deserialize_message(serialize_message(tf.transforms_message(items, 7_000_000_123)),
                                   tf.TFMessage)
    assert deserialize_message(tf_message_cdr(items, 7_000_000_123), tf.TFMessage) == expected
    for bad in ([('world', 'a', [0, 0, np.nan], np.eye(3))], [('world', 'a', [0, 0, 0],
                                                                2 * np.eye(3))]):
        for write in (tf.transforms_message, tf_message_cdr):
            with pytest.raises(ValueError, match='finite|orthonormal'):
                write(bad, 5)
