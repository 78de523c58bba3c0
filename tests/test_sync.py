"""The N-way stamp synchroniser, without DDS: shuffled stamped inputs, asserted output sets.

Modelled on ros2/message_filters test/test_approxsync.py: build the streams a rig of triggered
cameras would send (frames ``PERIOD`` apart, per-camera jitter, random losses), interleave them
the way several DDS writers do (any order across cameras, stamp order within one), and compare
what comes out with the frames that every camera delivered.
"""

import numpy as np
import pytest

from occ_fusion.sync import DROP_REASONS, StampSynchronizer, SyncedSet

MS = 1_000_000
PERIOD = 40 * MS


def make_streams(rng, num_inputs, num_frames, jitter_ns=0, loss=0.0):
    """Per input, the list of (stamp_ns, (input, frame)) it sends, in stamp order."""
    streams = []
    for i in range(num_inputs):
        msgs = []
        for f in range(num_frames):
            if rng.random() < loss:
                continue
            stamp = 1_000 * MS + f * PERIOD + int(rng.integers(-jitter_ns, jitter_ns + 1))
            msgs.append((stamp, (i, f)))
        streams.append(msgs)
    return streams


def interleave(rng, streams, max_lead=3):
    """Merge the streams in random order, in stamp order per stream, no stream more than
    ``max_lead`` frames ahead of the slowest (what a bounded queue can absorb)."""
    pos = [0] * len(streams)
    out = []
    while True:
        open_ = [i for i, s in enumerate(streams) if pos[i] < len(s)]
        if not open_:
            return out
        slowest = min(streams[i][pos[i]][0] for i in open_)
        choices = [i for i in open_ if streams[i][pos[i]][0] <= slowest + max_lead * PERIOD]
        i = int(rng.choice(choices))
        stamp, payload = streams[i][pos[i]]
        out.append((i, stamp, payload))
        pos[i] += 1


def feed(sync, messages):
    sets, absent, back = [], [], []
    for i, stamp, payload in messages:
        up = sync.add(i, stamp, payload)
        sets += up.sets
        absent += up.went_absent
        back += up.came_back
    return sets, absent, back


def complete_frames(streams):
    frames = [{p[1] for _, p in s} for s in streams]
    return sorted(set.intersection(*frames))


def messages_in_sets(sync):
    """Messages received minus those dropped or still queued: what went out in sets."""
    queued = sum(sync.queued(i) for i in range(sync.num_inputs))
    return sum(sync.received) - sum(sync.drops.values()) - queued


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_exact_matching_emits_exactly_the_complete_frames(seed):
    rng = np.random.default_rng(seed)
    streams = make_streams(rng, num_inputs=8, num_frames=200, loss=0.05)
    sync = StampSynchronizer(8, slop_ns=0, queue_size=10)
    sets, absent, back = feed(sync, interleave(rng, streams))
    expected = complete_frames(streams)
    assert [s.items[0][1] for s in sets] == expected
    for s in sets:
        assert s.present == tuple(range(8))
        assert {p[1] for p in s.items} == {s.items[0][1]}  # one frame per set
        assert s.stamps_ns == (s.stamp_ns,) * 8
    stamps = [s.stamp_ns for s in sets]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert not absent and not back
    assert sync.drops['queue_full'] == 0
    assert messages_in_sets(sync) == 8 * len(sets)
    # Every message of an incomplete frame is dropped as unmatched, except at the stream's end
    # where the last incomplete frames may still wait in the queues.
    sent = sum(len(s) for s in streams)
    queued = sum(sync.queued(i) for i in range(8))
    assert sync.drops['unmatched'] + queued == sent - 8 * len(expected)
    # Frames: every frame any message of which arrived is a set, counted incomplete, or still
    # waiting in the queues at the end.
    seen = {p[1] for st in streams for _, p in st}
    waiting = {e[2][1] for q in sync._queues for e in q}
    assert len(sets) + sync.frames_incomplete + len(waiting) == len(seen)
    assert sync.frames_incomplete == len(seen) - len(expected) - len(waiting) > 0


@pytest.mark.parametrize('seed', [3, 4, 5])
def test_approximate_matching_with_jitter_and_loss(seed):
    rng = np.random.default_rng(seed)
    jitter = 4 * MS
    slop = 10 * MS  # > 2 * jitter, < PERIOD / 2
    streams = make_streams(rng, num_inputs=8, num_frames=200, jitter_ns=jitter, loss=0.05)
    sync = StampSynchronizer(8, slop_ns=slop, queue_size=10)
    sets, _, _ = feed(sync, interleave(rng, streams))
    assert [s.items[0][1] for s in sets] == complete_frames(streams)
    for s in sets:
        assert {p[1] for p in s.items} == {s.items[0][1]}
        assert s.spread_ns <= slop
        assert s.stamp_ns == max(s.stamps_ns)
    seen = {p[1] for st in streams for _, p in st}
    waiting = {e[2][1] for q in sync._queues for e in q}
    assert len(sets) + sync.frames_incomplete + len(waiting) == len(seen)
    # The same streams with exact matching find (almost) nothing: jitter breaks equality.
    exact = StampSynchronizer(8, slop_ns=0, queue_size=10)
    exact_sets, _, _ = feed(exact, interleave(rng, streams))
    assert len(exact_sets) < len(sets) // 10


def test_fully_shuffled_inputs_keep_the_invariants():
    """Out of order within an input too (not what DDS does): no crash, sets stay valid."""
    rng = np.random.default_rng(6)
    streams = make_streams(rng, num_inputs=4, num_frames=100, jitter_ns=2 * MS, loss=0.1)
    messages = [(i, st, p) for i, s in enumerate(streams) for st, p in s]
    rng.shuffle(messages)
    sync = StampSynchronizer(4, slop_ns=5 * MS, queue_size=20)
    sets, _, _ = feed(sync, messages)
    stamps = [s.stamp_ns for s in sets]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    for s in sets:
        assert s.spread_ns <= 5 * MS
        assert {p[1] for p in s.items} == {s.items[0][1]}
    assert sync.drops['late'] > 0  # shuffling delivers old stamps after newer sets
    assert messages_in_sets(sync) == 4 * len(sets)


def test_queue_is_bounded_and_declared_absence_releases_the_others():
    sync = StampSynchronizer(3, slop_ns=0, queue_size=5)
    sets = []
    for f in range(8):  # input 2 is silent
        for i in (0, 1):
            sets += sync.add(i, (f + 1) * PERIOD, (i, f)).sets
    assert sets == []
    assert sync.queued(0) == sync.queued(1) == 5
    # Input 0 overflows first and loses frames 0-2; input 1's frames 0-2 can then never match.
    assert sync.drops_by_input[0]['queue_full'] == 3
    assert sync.drops_by_input[1]['unmatched'] == 3
    up = sync.set_active(2, False)
    assert up.went_absent == (2,)
    assert [s.items[0][1] for s in up.sets] == [3, 4, 5, 6, 7]
    assert all(s.present == (0, 1) and s.items[2] is None for s in up.sets)
    # Declared absent stays absent: its messages are dropped, not used.
    assert not sync.add(2, 9 * PERIOD, (2, 8))
    assert sync.drops_by_input[2]['inactive'] == 1
    assert sync.set_active(2, True).came_back == (2,)
    sets = []
    for i in range(3):
        sets += sync.add(i, 10 * PERIOD, (i, 9)).sets
    assert len(sets) == 1 and sets[0].present == (0, 1, 2)


def test_camera_timeout_drops_out_once_and_takes_the_camera_back():
    period = 100 * MS
    sync = StampSynchronizer(3, slop_ns=0, queue_size=10, timeout_ns=300 * MS)
    messages = []
    for f in range(25):
        for i in range(3):
            if i == 2 and 6 <= f < 15:
                continue  # camera 2 stops sending between frames 6 and 14
            messages.append((i, f * period, (i, f)))
    sets, absent, back = feed(sync, messages)
    assert absent == [2] and back == [2]  # said once each way
    frames = [s.items[0][1] for s in sets]
    assert frames == list(range(25))  # frames 6..8 waited in the queues, then went out
    for s in sets:
        f = s.items[0][1]
        # Frame 15 went out before camera 2's first message back arrived (it came last).
        assert s.present == ((0, 1) if 6 <= f <= 15 else (0, 1, 2)), f
    assert sync.active == (True, True, True)


def test_a_lagging_camera_is_not_taken_back():
    period = 100 * MS
    sync = StampSynchronizer(3, timeout_ns=250 * MS)
    for f in range(10):
        sync.add(0, f * period, f)
        if f < 8:
            sync.add(1, f * period, f)  # camera 1 then stops: frames 8, 9 wait for it
    assert sync.active == (True, True, False)
    # Camera 2 wakes up with stamps 500 ms behind the newest: taking it back would only flap.
    up = sync.add(2, 4 * period + 1, 4)
    assert not up and sync.active == (True, True, False)
    assert sync.drops_by_input[2]['inactive'] == 1
    # Within the timeout of the newest stamp it is taken back, even though this message is late.
    up = sync.add(2, 8 * period, 8)
    assert up.came_back == (2,) and sync.active == (True, True, True)
    assert sync.drops_by_input[2]['late'] == 0  # frame 8 still waits for camera 1
    up = sync.add(1, 8 * period, 8)
    assert [s.present for s in up.sets] == [(0, 1, 2)]


def test_a_camera_that_arrives_last_comes_back():
    """While absent, the others form each set before its message arrives: it is taken back on
    a late message so that the next set waits for it."""
    sync = StampSynchronizer(2, timeout_ns=250 * MS)
    for f in range(5):
        sync.add(0, f * PERIOD * 3, f)
    assert sync.active == (True, False)
    assert sync.add(1, 4 * PERIOD * 3, 4).came_back == (1,)
    assert sync.drops_by_input[1]['late'] == 1
    assert not sync.add(0, 5 * PERIOD * 3, 5).sets
    up = sync.add(1, 5 * PERIOD * 3, 5)
    assert [s.present for s in up.sets] == [(0, 1)]


def test_late_and_duplicate_messages_are_dropped_as_late():
    sync = StampSynchronizer(2)
    sync.add(0, 5 * PERIOD, 'a')
    assert len(sync.add(1, 5 * PERIOD, 'b').sets) == 1
    sync.add(0, 5 * PERIOD, 'dup')
    sync.add(1, 4 * PERIOD, 'old')
    assert sync.drops == {**dict.fromkeys(DROP_REASONS, 0), 'late': 2}


def test_eight_cameras_with_deep_queues_stay_linear():
    """queue_size 50 and 8 inputs: 50**8 combinations for itertools.product; here O(N) per
    message."""
    rng = np.random.default_rng(7)
    streams = make_streams(rng, num_inputs=8, num_frames=1500, jitter_ns=3 * MS, loss=0.02)
    sync = StampSynchronizer(8, slop_ns=8 * MS, queue_size=50)
    sets, _, _ = feed(sync, interleave(rng, streams, max_lead=40))
    assert [s.items[0][1] for s in sets] == complete_frames(streams)


def test_bad_settings_and_indexes_raise_naming_them():
    with pytest.raises(ValueError, match='num_inputs'):
        StampSynchronizer(0)
    with pytest.raises(ValueError, match='slop_ns'):
        StampSynchronizer(2, slop_ns=-1)
    with pytest.raises(ValueError, match='queue_size'):
        StampSynchronizer(2, queue_size=0)
    with pytest.raises(ValueError, match='timeout_ns'):
        StampSynchronizer(2, timeout_ns=0)
    with pytest.raises(ValueError, match='input index'):
        StampSynchronizer(2).add(2, 0, None)


def test_synced_set_properties():
    s = SyncedSet(stamp_ns=30, items=('a', None, 'c'), stamps_ns=(25, None, 30))
    assert s.present == (0, 2)
    assert s.spread_ns == 5


def test_a_frame_fused_without_a_camera_that_went_inactive_is_not_counted_incomplete():
    sync = StampSynchronizer(3, slop_ns=0, queue_size=10)
    t = [1_000 * MS + f * PERIOD for f in range(4)]
    sync.add(0, t[0], 'a0')
    sync.add(1, t[0], 'b0')                 # camera 2 never sends frame 0
    up = sync.set_active(2, False)          # declared absent: frame 0 goes out without it
    assert [s.stamp_ns for s in up.sets] == [t[0]]
    sync.add(2, t[0], 'c0')                 # its late image of frame 0: dropped, frame was fused
    assert sync.drops['inactive'] == 1
    assert sync.frames_incomplete == 0
    sync.add(0, t[1], 'a1')                 # frame 1: camera 1 lost; frame 2 completes
    sync.add(0, t[2], 'a2')
    sync.add(1, t[2], 'b2')
    assert sync.frames_incomplete == 1
    assert sync.stats()['frames_incomplete'] == 1


def test_under_a_flood_a_camera_with_a_gap_is_not_dead_until_it_is_silent_in_wall_time_too():
    timeout = 250 * MS
    t = [1_000 * MS + f * PERIOD for f in range(40)]
    # 40x real time: a frame arrives every 1 ms of wall time; camera 2's images of frames
    # 5-24 are lost (0.8 s of stamps, 20 ms of wall time)

    def play(wall_per_frame_ns):
        sync = StampSynchronizer(3, queue_size=50, timeout_ns=timeout, wall_timeout_ns=timeout)
        absent = []
        for f, stamp in enumerate(t):
            for i in range(3):
                if not (i == 2 and 5 <= f < 25):
                    absent += sync.add(i, stamp, f, wall_ns=f * wall_per_frame_ns).went_absent
        return sync, absent

    flood, absent = play(MS)
    assert absent == []                         # never declared dead
    assert flood.frames_incomplete == 20        # its frames were dropped, and counted
    assert flood.emitted == 20
    # the same gap in real time (40 ms of wall time a frame): absent after the timeout
    live, absent = play(PERIOD)
    assert absent == [2]
    assert live.emitted > 30                    # the frames without it were fused
