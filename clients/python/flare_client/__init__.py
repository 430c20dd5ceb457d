"""flare_client: drive a flare farm from Python (notebooks, scripts).

    from flare_client import Farm
    farm = Farm(orchestrator="127.0.0.1:50054", sim="127.0.0.1:50051", policy="127.0.0.1:50052")
    for p in farm.run_evaluation("nightly", tasks=["coffee_d0"], methods=["retry", "oracle"], trials=10):
        print(p.episodes_done, "/", p.episodes_total, p.rates)
    rows = farm.results("nightly")                 # one dict per episode
    farm.list_adapters(); farm.load_adapter("coffee_d0_retry", "coffee_d0_retry", replace=True)
    with farm.episode("coffee_d0", seed=3) as ep:  # one episode, step by step, frames as numpy arrays
        for step in ep.steps(max_steps=50):
            step.frame  # (H, W, 3) uint8

Every call has a deadline (timeout_s) and raises a flare_client.errors.FlareError subclass named after
the gRPC status code, with the server's message. Stubs come from proto/ at build time (see
flare_client.generate); they are imported from $FLARE_CLIENT_GEN_DIR or flare_client/gen, and
generated there on first import when missing.
"""
import dataclasses
import os
import queue
import sys
from typing import Dict, Iterator, List, Optional

import grpc
import numpy as np

from . import errors, generate
from .errors import FlareError

_GEN = generate.default_dir()
if not os.path.exists(os.path.join(_GEN, "flare", "v1", "orchestrator_pb2.py")):
    generate.generate(_GEN)
if _GEN not in sys.path:
    sys.path.insert(0, _GEN)

from flare.v1 import common_pb2, orchestrator_pb2, orchestrator_pb2_grpc  # noqa: E402
from flare.v1 import policy_pb2, policy_pb2_grpc, sim_pb2, sim_pb2_grpc  # noqa: E402

__all__ = ["Farm", "Fault", "Progress", "Rate", "Episode", "Step", "FlareError", "errors", "METHODS"]

METHODS = {"base": orchestrator_pb2.METHOD_BASE, "retry": orchestrator_pb2.METHOD_RETRY,
           "flare": orchestrator_pb2.METHOD_FLARE, "reset_only": orchestrator_pb2.METHOD_RESET_ONLY,
           "oracle": orchestrator_pb2.METHOD_ORACLE, "oracle_reset_only": orchestrator_pb2.METHOD_ORACLE_RESET_ONLY}
_METHOD_NAMES = {v: k for k, v in METHODS.items()}
_OUTCOMES = {orchestrator_pb2.EPISODE_OUTCOME_SUCCESS: "success", orchestrator_pb2.EPISODE_OUTCOME_FAILURE: "failure",
             orchestrator_pb2.EPISODE_OUTCOME_ERROR: "error"}
_FAULTS = {"displace": sim_pb2.FAULT_KIND_DISPLACE, "topple": sim_pb2.FAULT_KIND_TOPPLE,
           "drop": sim_pb2.FAULT_KIND_DROP, "push_arm": sim_pb2.FAULT_KIND_PUSH_ARM}
# Message size limits, matching the servers' defaults (sim 16 MiB, arbiter 64 MiB).
_CHANNEL_OPTIONS = [("grpc.max_receive_message_length", 64 << 20), ("grpc.max_send_message_length", 16 << 20)]


@dataclasses.dataclass(frozen=True)
class Fault:
    """A fault injected at a control step: kind is displace, topple, drop or push_arm."""
    step: int
    kind: str
    object: str = ""
    magnitude_m: float = 0.0


@dataclasses.dataclass(frozen=True)
class Rate:
    task: str
    method: str
    episodes: int
    successes: int
    success_rate: float


@dataclasses.dataclass(frozen=True)
class Progress:
    evaluation_id: str
    episodes_done: int
    episodes_total: int
    finished: bool
    rates: List[Rate]
    latest: Optional[dict]  # the episode that just finished, as a results() row


@dataclasses.dataclass(frozen=True)
class Step:
    step: int
    frame: Optional[np.ndarray]  # (H, W, 3) uint8 of the episode's camera; None without images
    action: List[float]
    reward: float
    success: bool
    done: bool
    low_dim: Dict[str, np.ndarray]


def _method(m):
    if m not in METHODS:
        raise ValueError(f"unknown method {m!r}; expected one of {', '.join(METHODS)}")
    return METHODS[m]


def _row(r):
    return {"evaluation_id": r.evaluation_id, "task": r.spec.task_id, "method": _METHOD_NAMES.get(r.spec.method, ""),
            "trial": r.spec.trial, "seed": r.spec.seed, "outcome": _OUTCOMES.get(r.outcome, "unspecified"),
            "steps": r.steps, "resets": r.resets, "wall_time_s": r.wall_time_s, "video_path": r.video_path,
            "error_message": r.error_message}


def _rate(r):
    return Rate(r.task_id, _METHOD_NAMES.get(r.method, ""), r.episodes, r.successes, r.success_rate)


def image_to_array(img):
    """A flare.v1.Image as an (H, W, 3) uint8 array."""
    want = 3 * img.width_px * img.height_px
    if len(img.rgb) != want:
        raise ValueError(f"image has {len(img.rgb)} bytes, expected {want} for {img.width_px}x{img.height_px} RGB")
    return np.frombuffer(img.rgb, dtype=np.uint8).reshape(img.height_px, img.width_px, 3)


class _Service:
    def __init__(self, address, name, stub_cls, timeout_s, token=None, root_certificates=None, server_name=None):
        if not address:
            raise ValueError(f"no address for {name}: pass {name}='host:port'")
        self.address, self.name, self.timeout_s = address, name, timeout_s
        self.metadata = (("authorization", f"Bearer {token}"),) if token else None
        if root_certificates is not None:
            creds = grpc.ssl_channel_credentials(root_certificates=root_certificates or None)
            options = _CHANNEL_OPTIONS + ([("grpc.ssl_target_name_override", server_name)] if server_name else [])
            self.channel = grpc.secure_channel(address, creds, options=options)
        else:
            self.channel = grpc.insecure_channel(address, options=_CHANNEL_OPTIONS)
        self.stub = stub_cls(self.channel)

    def call(self, method, request, timeout_s=None):
        try:
            return getattr(self.stub, method)(request, timeout=timeout_s or self.timeout_s, metadata=self.metadata)
        except grpc.RpcError as e:
            raise errors.from_rpc_error(f"{self.name}.{method} ({self.address})", e) from None


class Farm:
    """Clients of a farm's services. Each address is host:port; pass only those you use.

    timeout_s is the deadline of every unary call; eval_timeout_s bounds a whole run_evaluation stream.
    token, when given, is sent as "authorization: Bearer <token>" on every call (services started with
    --auth_token_file check it). tls=True uses TLS with the system's roots, or the PEM bytes tls_roots
    when given (services started with --tls_cert); off by default. tls_server_name is the name checked
    against the servers' certificates instead of the address host. See docs/deployment.md, Security.
    """

    def __init__(self, orchestrator=None, sim=None, policy=None, timeout_s=30.0, eval_timeout_s=3600.0,
                 token=None, tls=False, tls_roots=None, tls_server_name=None):
        self.timeout_s, self.eval_timeout_s = timeout_s, eval_timeout_s
        self._token = token
        self._roots = (tls_roots or b"") if (tls or tls_roots or tls_server_name) else None
        self._server_name = tls_server_name
        self._addr = {"orchestrator": orchestrator, "sim": sim, "policy": policy}
        self._svc = {}

    def _service(self, name):
        if name not in self._svc:
            stub = {"orchestrator": orchestrator_pb2_grpc.OrchestratorServiceStub,
                    "sim": sim_pb2_grpc.SimServiceStub, "policy": policy_pb2_grpc.PolicyServiceStub}[name]
            self._svc[name] = _Service(self._addr[name], name, stub, self.timeout_s, self._token, self._roots,
                                       self._server_name)
        return self._svc[name]

    def close(self):
        for s in self._svc.values():
            s.channel.close()
        self._svc.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- evaluations (orchestrator) ----
    def run_evaluation(self, evaluation_id, tasks, methods=("retry", "oracle"), trials=10, horizon=0, seed=0,
                       concurrency=0, faults=(), record_videos=False, arbiter_backend="", stall_kick_steps=0,
                       stall_kick_m=0.0) -> Iterator[Progress]:
        """Starts (or resumes, for a known id) an evaluation; yields Progress after each episode.

        stall_kick_steps > 0 turns on stall kicks (not in FLARE; docs/orchestrator.md): a hand held
        still that many control steps is driven stall_kick_m (0: 0.08 m) off, then the policy plans again.
        """
        req = orchestrator_pb2.RunEvaluationRequest(
            evaluation_id=evaluation_id, task_ids=list(tasks), methods=[_method(m) for m in methods],
            trials_per_task=trials, base_seed=seed, max_concurrent_episodes=concurrency, horizon_steps=horizon,
            record_videos=record_videos, arbiter_backend=arbiter_backend, stall_kick_still_steps=stall_kick_steps,
            stall_kick_distance_m=stall_kick_m)
        for f in faults:
            if f.kind not in _FAULTS:
                raise ValueError(f"unknown fault kind {f.kind!r}; expected one of {', '.join(_FAULTS)}")
            req.faults.add(step=f.step, kind=_FAULTS[f.kind], object=f.object, magnitude=f.magnitude_m)
        svc = self._service("orchestrator")
        try:
            for p in svc.stub.RunEvaluation(req, timeout=self.eval_timeout_s, metadata=svc.metadata):
                yield Progress(p.evaluation_id, p.episodes_done, p.episodes_total, p.finished,
                               [_rate(r) for r in p.rates], _row(p.latest) if p.HasField("latest") else None)
        except grpc.RpcError as e:
            raise errors.from_rpc_error(f"orchestrator.RunEvaluation ({svc.address})", e) from None

    def results(self, evaluation_id, task="", method=None) -> List[dict]:
        """Stored episodes of an evaluation as plain rows (dicts), optionally of one task or method."""
        req = orchestrator_pb2.GetResultsRequest(evaluation_id=evaluation_id, task_id=task,
                                                 method=_method(method) if method else 0)
        return [_row(r) for r in self._service("orchestrator").call("GetResults", req).episodes]

    def success_rates(self, evaluation_id) -> List[Rate]:
        req = orchestrator_pb2.GetResultsRequest(evaluation_id=evaluation_id)
        return [_rate(r) for r in self._service("orchestrator").call("GetResults", req).rates]

    # ---- adapters (policy) ----
    def list_adapters(self) -> List[dict]:
        resp = self._service("policy").call("ListAdapters", policy_pb2.ListAdaptersRequest())
        return [{"adapter_id": a.adapter_id, "path": a.path, "rank": a.rank, "task": a.task_id,
                 "reset_object": a.reset_object, "parameters": a.parameter_count, "instruction": a.instruction}
                for a in resp.adapters]

    def load_adapter(self, adapter_id, path, replace=False) -> dict:
        """Loads a PEFT adapter directory (inside the server's adapter root) under adapter_id."""
        a = self._service("policy").call("LoadAdapter", policy_pb2.LoadAdapterRequest(
            adapter_id=adapter_id, path=path, replace=replace)).adapter
        return {"adapter_id": a.adapter_id, "path": a.path, "rank": a.rank, "task": a.task_id,
                "reset_object": a.reset_object, "load_s": a.load_s}

    # ---- one episode, step by step (sim + policy) ----
    def episode(self, task, seed=0, adapter=None, camera="agentview_image", image_px=84):
        """A context manager: one simulator session driven by the policy; see Episode.steps().

        adapter defaults to the task's retry adapter (<task>_retry or <task>), else its base one
        (<task>_base or <task>_noperturb), else the bare backbone; camera=None renders no frames."""
        return Episode(self, task, seed, adapter, camera, image_px)


class Episode:
    """One closed-loop episode without recovery: the policy's adapter acts, the simulator steps."""

    def __init__(self, farm, task, seed, adapter, camera, image_px):
        self._farm, self.task, self.seed, self.camera = farm, task, seed, camera
        self._sim, self._policy = farm._service("sim"), farm._service("policy")
        if adapter is None:
            ids = {a["adapter_id"] for a in farm.list_adapters()}
            # The retry-capable task adapter first, by either naming convention, then the base one.
            order = (f"{task}_retry", task, f"{task}_base", f"{task}_noperturb")
            adapter = next((a for a in order if a in ids), "base")
        self.adapter = adapter
        created = self._sim.call("CreateSession", sim_pb2.CreateSessionRequest(
            task_id=task, image_width_px=image_px, image_height_px=image_px, render_images=camera is not None))
        self.session_id, self.info = created.session_id, created.task
        self._requests = queue.Queue()
        self._responses = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if self._responses is not None:
            self._requests.put(None)
            self._responses.cancel()
            self._responses = None
        if self.session_id:
            try:
                self._sim.call("CloseSession", sim_pb2.CloseSessionRequest(session_id=self.session_id))
            finally:
                self.session_id = ""

    def _frame(self, obs):
        for im in obs.images:
            if im.name == self.camera:
                return image_to_array(im.image)
        return None

    def _step_stream(self):
        def gen():
            while True:
                r = self._requests.get()
                if r is None:
                    return
                yield r
        return self._sim.stub.Step(gen(), timeout=self._farm.eval_timeout_s, metadata=self._sim.metadata)

    def steps(self, max_steps=None) -> Iterator[Step]:
        """Resets the scene with the seed and yields a Step after every action until done or max_steps."""
        obs = self._sim.call("Reset", sim_pb2.ResetRequest(session_id=self.session_id, seed=self.seed)).observation
        yield Step(0, self._frame(obs), [], 0.0, False, False, {k: np.array(v.values) for k, v in obs.low_dim.items()})
        self._responses = self._step_stream()
        limit = max_steps or self.info.horizon_steps
        n = 0
        try:
            while n < limit:
                lowdim_only = common_pb2.Observation(time_s=obs.time_s, step=obs.step)
                for k, v in obs.low_dim.items():
                    lowdim_only.low_dim[k].values.extend(v.values)
                chunk = self._policy.call("Infer", policy_pb2.InferRequest(adapter_id=self.adapter,
                                                                           observation=lowdim_only)).chunk
                for a in chunk.actions:
                    self._requests.put(sim_pb2.StepRequest(session_id=self.session_id, action=a))
                    resp = next(self._responses)
                    obs, n = resp.observation, n + 1
                    yield Step(n, self._frame(obs), list(a.values), resp.reward, resp.success, resp.done,
                               {k: np.array(v.values) for k, v in obs.low_dim.items()})
                    if resp.done or n >= limit:
                        return
        except grpc.RpcError as e:
            raise errors.from_rpc_error(f"sim.Step ({self._sim.address})", e) from None
