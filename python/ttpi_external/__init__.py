"""Serve a system's dynamics to ttpi from Python.

ttpi (policy iteration with tensor trains) asks for the dynamics of an external system
in batches over zenoh: each call is a `StepQuery` frame with `states` (N x ds) and
`actions` (N x da) on the key `ttpi/dynamics/<name>/step`, answered with the next states
(N x ds) and the per-step rewards (N, already multiplied by dt). `serve` does the zenoh
and frame work; you write `step` with vectorised numpy:

    import numpy as np
    from ttpi_external import serve

    def step(states, actions):          # (N, ds), (N, da) float64 arrays
        ...
        return next_states, reward      # (N, ds), (N,)

    serve("my-system.json", step)       # blocks; Ctrl-C ends it

and train with `ttpi train external --spec my-system.json` (in process, the default) or
with `--workers zenoh` (ttpi-workers call the same process). The spec (JSON) is the
system's description: variables and grids, dt, gamma, evaluation protocol (see the
`worker::spec` docs of ttpi). Both sides read the same file; the process serves it on
`ttpi/dynamics/<name>/spec` and ttpi refuses to train against a different one.

On a GPU: keep this boundary in numpy and convert inside `step`, e.g. with torch
`torch.from_numpy(states).cuda()` ... `.cpu().numpy()`, or with JAX `jnp.asarray(states)`
... `np.asarray(result)`; the batches are large (up to `external.max_rows`, default
16384 rows), so one transfer each way per call amortises well. Neither is a dependency.

Errors in `step` (an exception, a wrong shape, a NaN) are sent back as one line; ttpi
stops training with it, naming the system, the batch and the first bad row.
"""

import json
import signal
import sys
import threading

import numpy as np
import zenoh

from . import frames

__all__ = ["serve", "load_spec", "frames"]


def load_spec(spec):
    """A spec as a dict, from a dict, a JSON string or a path to a JSON file."""
    if isinstance(spec, dict):
        return spec
    text = str(spec)
    if text.lstrip().startswith("{"):
        return json.loads(text)
    with open(text, encoding="utf-8") as f:
        return json.load(f)


def _config(connect, listen, mode):
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def _answer_step(spec_dims, step, query):
    ds, da = spec_dims
    batch = 0
    try:
        data = query.payload.to_bytes() if query.payload is not None else b""
        batch, states, actions = frames.decode_step_query(data)
        n = states.shape[0]
        if states.shape[1] != ds or actions.shape[1] != da:
            raise ValueError(f"query has {states.shape[1]} state and {actions.shape[1]} action columns, the spec {ds} and {da}")
        out = step(states, actions)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise TypeError("step must return (next_states, reward)")
        nxt = np.asarray(out[0], dtype=np.float64)
        rew = np.asarray(out[1], dtype=np.float64)
        if rew.ndim == 2 and rew.shape[1] == 1:  # an (N, 1) column is accepted too
            rew = rew[:, 0]
        if nxt.shape != (n, ds):
            raise ValueError(f"step returned next states of shape {nxt.shape}, expected {(n, ds)}")
        if rew.shape != (n,):
            raise ValueError(f"step returned rewards of shape {rew.shape}, expected {(n,)}")
        reply = frames.encode_step_reply(batch, nxt, rew)
    except Exception as e:  # the user's code: any failure goes back as one line
        reply = frames.encode_error(f"{type(e).__name__}: {e}", batch)
    query.reply(query.key_expr, reply)


def _answer_episode(success, query):
    try:
        data = query.payload.to_bytes() if query.payload is not None else b""
        states, actions = frames.decode_episode_query(data)
        verdict = success(states, actions)
        ok, mu = (verdict if isinstance(verdict, tuple) else (verdict, None))
        reply = frames.encode_episode_reply(bool(ok), None if not ok else mu)
    except Exception as e:
        reply = frames.encode_error(f"{type(e).__name__}: {e}")
    query.reply(query.key_expr, reply)


def serve(spec, step, success=None, connect=("tcp/127.0.0.1:7447",), listen=(), mode="peer", stop=None):
    """Answers ttpi's step queries for `spec` with `step` until Ctrl-C / SIGTERM (or
    until the `threading.Event` `stop` is set).

    - spec: path to the JSON spec, its text, or the dict.
    - step(states, actions) -> (next_states, reward): (N, ds) and (N, da) float64 in,
      (N, ds) and (N,) out, N up to the spec's external.max_rows.
    - success(states, actions) -> bool or (bool, mu), for a spec whose
      protocol.success.rule is "external": states is (T+1, ds) with the initial state
      first, actions (T, da).
    - connect / listen / mode: the zenoh session (default: connect to a ttpi on this
      machine, which listens on tcp/127.0.0.1:7447).
    """
    desc = load_spec(spec)
    name = desc["name"]
    dims = (len(desc["states"]), len(desc["actions"]))
    rule = desc.get("protocol", {}).get("success", {}).get("rule")
    if rule == "external" and success is None:
        raise ValueError(f"spec '{name}' asks for an external success rule: pass success=")
    text = json.dumps(desc)
    base = f"ttpi/dynamics/{name}"
    session = zenoh.open(_config(connect, listen, mode))
    keep = [
        session.declare_queryable(f"{base}/step", lambda q: _answer_step(dims, step, q)),
        session.declare_queryable(f"{base}/spec", lambda q: q.reply(q.key_expr, text.encode("utf-8"))),
    ]
    if success is not None:
        keep.append(session.declare_queryable(f"{base}/episode", lambda q: _answer_episode(success, q)))
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"serving {base}/step", flush=True)
    try:
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        for q in keep:
            q.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit("run your own script: from ttpi_external import serve")
