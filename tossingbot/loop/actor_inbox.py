"""``ActorInbox``: the messages of ``run --actors N``'s actor processes to the driver, one pipe per actor.

Not one shared ``multiprocessing.Queue``: its writers share a lock and a pipe, so an actor killed (``kill -9``)
while its queue's feeder thread writes leaves that lock held, or half a message in the pipe, and every other actor
then waits forever. Here each actor writes only to its own pipe: a pipe whose writer died mid-message ends there
(the half message is dropped), and the others are not touched.
"""

from __future__ import annotations

from multiprocessing.connection import Connection, wait


class ActorInbox:
    """The driver's ends of the actors' pipes, by actor; ``ctx``: the multiprocessing context the actors run in."""

    def __init__(self, ctx):
        self._ctx = ctx
        self._pipes: dict[int, Connection] = {}

    def open(self, actor: int) -> Connection:
        """A fresh pipe for ``actor`` (its old one, if any, is closed): the writing end, to hand to the actor's
        process; the caller closes its own copy of it once the process started."""
        self.close(actor)
        reader, writer = self._ctx.Pipe(duplex=False)
        self._pipes[actor] = reader
        return writer

    def is_open(self, actor: int) -> bool:
        """Whether ``actor``'s pipe may still bring messages (it has not ended)."""
        return actor in self._pipes

    def get(self, timeout: float) -> list[tuple[int, object]]:
        """The messages that arrived within ``timeout`` s, at most one per actor, as (actor, message); [] if none.
        A pipe that ended (its actor exited, or was killed mid-message) is closed and left out from then on."""
        by_conn = {conn: a for a, conn in self._pipes.items()}
        out = []
        for conn in wait(list(by_conn), timeout):
            msg = self._recv(by_conn[conn])
            if msg is not None:
                out.append((by_conn[conn], msg))
        return out

    def drain(self, actor: int) -> list:
        """Every message left in the pipe of ``actor``, whose process has exited, up to the pipe's end (a half
        message at the end is dropped); the pipe is closed."""
        out = []
        while self.is_open(actor):
            msg = self._recv(actor)
            if msg is not None:
                out.append(msg)
        return out

    def close(self, actor: int | None = None) -> None:
        """Close ``actor``'s pipe (None: every pipe)."""
        for a in list(self._pipes) if actor is None else [actor]:
            conn = self._pipes.pop(a, None)
            if conn is not None:
                conn.close()

    def _recv(self, actor: int):
        """``actor``'s next message (blocks until it is whole), or None when its pipe ended (then closed)."""
        try:
            return self._pipes[actor].recv()
        except (EOFError, OSError):
            self.close(actor)
            return None
