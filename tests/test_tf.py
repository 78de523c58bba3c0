"""/tf and /tf_static of output.mcap: CDR through rosbags' type store, poses that add up."""

import numpy as np
from scipy.spatial.transform import Rotation

from blob_tracker.robot_model import link_poses
from occ_msgs_py import camera as cam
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
