"""ffsm_interfaces.spin.TakeLoop: every message is served, in order within a topic, and after a
wait only the subscriptions that wait found ready are taken from (the cost the recorder paid on
its 18 subscriptions)."""
from __future__ import annotations

import time

from rosnode import TestSideNode


def _take_loop_node(ros_domain, topics):
    from std_msgs.msg import Int32

    from ffsm_interfaces.spin import TakeLoop
    side = TestSideNode('take_loop_test')
    got: list[tuple[str, int]] = []
    for t in topics:
        side.node.create_subscription(Int32, t, lambda m, t=t: got.append((t, m.data)), 100)
    pubs = {t: side.node.create_publisher(Int32, t, 100) for t in topics}
    loop = TakeLoop(side.node)
    return side, loop, pubs, got


def _count_takes(loop):
    """Wrap every taker so each take is counted per topic."""
    counts = {}
    for i, (take, msg_type, raw, cb, msg_only) in enumerate(loop._takers):
        topic = loop._subs[i].topic_name
        counts[topic] = 0

        def counted(mt, r, take=take, topic=topic):
            counts[topic] += 1
            return take(mt, r)
        loop._takers[i] = (counted, msg_type, raw, cb, msg_only)
    return counts


def test_after_a_wait_only_ready_subscriptions_are_taken_and_nothing_is_lost(ros_domain):
    from std_msgs.msg import Int32
    topics = [f'/take_loop/t{i}' for i in range(6)]
    side, loop, pubs, got = _take_loop_node(ros_domain, topics)
    try:
        deadline = time.monotonic() + 10
        while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.monotonic() < deadline:
            time.sleep(0.02)
        counts = _count_takes(loop)
        for k in range(5):                                # 5 messages on t1, 3 on t4, none elsewhere
            pubs['/take_loop/t1'].publish(Int32(data=k))
            if k < 3:
                pubs['/take_loop/t4'].publish(Int32(data=100 + k))
        want = 8
        deadline = time.monotonic() + 10
        while len(got) < want and time.monotonic() < deadline:
            if loop.wait(0.05):
                loop.take_pending()
        assert [v for t, v in got if t == '/take_loop/t1'] == list(range(5))
        assert [v for t, v in got if t == '/take_loop/t4'] == [100, 101, 102]
        idle = [counts[t] for t in topics if t not in ('/take_loop/t1', '/take_loop/t4')]
        assert idle == [0, 0, 0, 0], counts                # never tried: not ready at any wait
        # without a wait since the last call, every subscription is tried (the drain of a caller
        # that has not waited: it must not miss what arrived meanwhile)
        pubs['/take_loop/t5'].publish(Int32(data=7))
        deadline = time.monotonic() + 10
        while ('/take_loop/t5', 7) not in got and time.monotonic() < deadline:
            loop.take_pending()
            time.sleep(0.01)
        assert ('/take_loop/t5', 7) in got
        assert counts['/take_loop/t0'] > 0
    finally:
        loop.shutdown()
        side.close()


def test_freeze_heap_moves_the_start_up_objects_out_of_the_collections():
    """ffsm_interfaces.spin.freeze_heap (every node's start, before its loop): the objects alive at
    that moment are in the permanent generation, so a full collection no longer walks them (in a
    subprocess: this test process is left as it was)."""
    import subprocess
    import sys
    code = ("import gc, json; import numpy; from ffsm_interfaces.spin import freeze_heap\n"
            "before = len(gc.get_objects()); freeze_heap()\n"
            "print(json.dumps([before, gc.get_freeze_count(), len(gc.get_objects())]))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True).stdout
    import json
    before, frozen, after = json.loads(out)
    assert frozen >= 0.9 * before and after < 0.05 * before, (before, frozen, after)
