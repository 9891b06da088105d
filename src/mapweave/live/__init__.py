"""Live collaborative mapping: agents stream their sessions to a fusion server over zenoh.

The flow of paper 004 §III-C split across processes (docs/live.md):

- :mod:`.protocol`: the wire format (checksummed chunks of *parts*; a part is one piece of an
  agent's session: its start, one keyframe's submap voxels, one keyframe's cloud, its end) and
  the zenoh key expressions.
- :mod:`.stream`: an agent's session cut into parts in recorded time order, each with its
  release time and send priority.
- :mod:`.budget`: the token bucket that keeps the agent within its byte budget, and the
  per-interval byte log.
- :mod:`.inbox`: the server's persisted inbox (chunks -> parts, written atomically) and the
  partial session folders rebuilt from the parts received so far.
- :mod:`.server` / :mod:`.agent`: ``mapweave serve`` and ``mapweave agent``.
- :mod:`.link`: opening a zenoh session on an endpoint (multicast scouting off), and the
  test bench's fault injector (lose, duplicate, reorder, corrupt) between agent and server.

zenoh is the ``cluster`` extra: :func:`require_zenoh` names it when it is missing.
"""

from mapweave.errors import MapweaveError


def require_zenoh(command: str):
    """The ``zenoh`` module, or MapweaveError (exit 2) naming ``command`` and the ``cluster``
    extra when it is not installed; called before any work."""
    try:
        import zenoh
    except ImportError as e:
        raise MapweaveError(
            f"{command} needs eclipse-zenoh (pip install 'mapweave[cluster]'): {e}"
        ) from e
    return zenoh
