"""`ActorInbox`: one pipe per actor, so an actor killed mid-message holds up no other (loop/actor_inbox.py)."""

import multiprocessing as mp
import os
import signal
import time

from tossingbot.loop.actor_inbox import ActorInbox

BIG = b"x" * (20 * 1024 * 1024)  # far more than a pipe holds: its writer is mid-message until it is read


def send_then_block(outbox, started) -> None:
    outbox.send(("step", 1, "before", None))
    started.set()
    outbox.send(("step", 1, BIG, None))  # blocks: nobody reads it


def send_two(outbox, go) -> None:
    outbox.send(("step", 0, "first", None))
    go.wait(60)
    outbox.send(("step", 0, "after the other's death", None))
    outbox.send(("done", 0, None, None))


def gather(inbox, actor, want, timeout=30.0) -> list:
    got, t_end = [], time.monotonic() + timeout
    while len(got) < want and time.monotonic() < t_end:
        got += [m for a, m in inbox.get(timeout=0.1) if a == actor]
    return got


def test_an_actor_killed_mid_message_holds_up_no_other_and_its_half_message_is_dropped():
    ctx = mp.get_context("fork")  # plain senders: no simulator, no torch threads
    inbox = ActorInbox(ctx)
    started, go = ctx.Event(), ctx.Event()
    procs = []
    for target, a, ev in ((send_two, 0, go), (send_then_block, 1, started)):
        outbox = inbox.open(a)
        procs.append(ctx.Process(target=target, args=(outbox, ev), daemon=True))
        procs[-1].start()
        outbox.close()
    try:
        assert started.wait(60)
        time.sleep(0.3)  # actor 1 is inside its 20 MB send
        os.kill(procs[1].pid, signal.SIGKILL)
        procs[1].join(30)
        go.set()
        assert [m[2] for m in gather(inbox, 0, 3)] == ["first", "after the other's death", None]
        rest = inbox.drain(1)  # what actor 1 sent whole, unless get() read it already; never the half message
        assert [m[2] for m in rest] in ([], ["before"]) and not inbox.is_open(1)
        procs[0].join(30)
        assert inbox.get(timeout=0.5) == [] and not inbox.is_open(0)  # its pipe ended with its exit
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
        inbox.close()


def test_a_fresh_pipe_replaces_the_old_one():
    inbox = ActorInbox(mp.get_context("fork"))
    first = inbox.open(0)
    second = inbox.open(0)  # a restarted actor: the old reader is closed
    first.close()
    second.send("hello")
    assert inbox.get(timeout=5) == [(0, "hello")]
    second.close()
    assert inbox.drain(0) == [] and not inbox.is_open(0)
