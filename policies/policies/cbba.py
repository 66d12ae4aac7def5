"""Consensus-Based Bundle Algorithm (Choi, Brunet and How, 2009), decentralized.

Each agent i keeps a bundle b_i (tasks in the order it took them), a path p_i (the same
tasks in the order it will visit them), winning bids y_i[j], winners z_i[j] (NONE until
some agent bids: never a robot index by default) and timestamps s_i[k] (when it last had
information from agent k). Synchronous rounds over a communication graph:

1. bundle construction: while |b_i| < L, bid for the eligible task of highest marginal
   score c_ij = max over insertion positions n of S(p_i (+)_n j) - S(p_i) (the score
   depends on where j goes: plans.PathScore), if it beats the agent's current belief
   y_ij (ties: the lower agent index wins); append it to b_i, insert it in p_i.
2. every agent broadcasts (y_i, z_i, s_i) to its neighbours (one message per agent per
   round, counted in `messages`);
3. consensus: agent i applies the update / reset / leave rules of Choi et al. Table 1 to
   each neighbour's message, comparing with the timestamps *as they were before this
   round*; only then are the timestamps updated (s_ik = now for neighbours k, otherwise
   s_im = max over neighbours of s_km). An agent outbid on the n-th task of its bundle
   drops it and every task after it (those later ones also lose y = 0, z = NONE).

Convergence: the run stops when no agent's bundle, bids or winners changed for D + 1
consecutive rounds, D the diameter of the communication graph (information from any agent
reaches every other in D rounds); a cap of 2 (M N + 1)(D + 1) rounds ends a run that
cycles (scores without diminishing marginal gain may), reported as converged = False.
The graph is complete by default; with comm_range, robots within that distance (the
world's units: cells on a grid) are neighbours; components of a disconnected graph agree
only within themselves (the world then resolves what they both claim).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from sim_node.topics import BIDS

from .exchange import Exchange
from .options import CBBA_OPTIONS
from .plans import NONE, Instance, PathScore, PlanPolicy, instance_of

EPS = 1e-12


def beats(y1, z1, y2, z2):
    """Bid (y1 by z1) beats (y2 by z2): higher, or equal and by a lower agent index.
    NONE counts as no agent (any positive bid beats it). Works on arrays."""
    z1 = np.where(np.asarray(z1) == NONE, np.iinfo(np.int64).max, z1)
    z2 = np.where(np.asarray(z2) == NONE, np.iinfo(np.int64).max, z2)
    y1, y2 = np.asarray(y1, dtype=float), np.asarray(y2, dtype=float)
    return (y1 > y2 + EPS) | ((np.abs(y1 - y2) <= EPS) & (z1 < z2))


@dataclass
class Message:
    sender: int
    y: np.ndarray
    z: np.ndarray
    s: np.ndarray
    changed: bool = True  # did the sender's state change in its last round (termination)


class CBBAAgent:
    def __init__(self, i: int, n: int, m: int):
        self.i, self.n, self.m = i, n, m
        self.bundle: list[int] = []
        self.path: list[int] = []
        self.y = np.zeros(m)
        self.z = np.full(m, NONE, dtype=np.int64)
        self.s = np.zeros(n)

    def state(self) -> tuple:
        return (tuple(self.bundle), tuple(self.path), self.y.tobytes(), self.z.tobytes())

    def build(self, inst: Instance, score: PathScore, limit: int, warp: bool = False) -> None:
        """Phase 1: add tasks while the agent can outbid its own belief of the winners."""
        i = self.i
        while len(self.bundle) < limit:
            taken = np.zeros(self.m, dtype=bool)
            taken[self.bundle] = True
            cand = np.nonzero(inst.eligible[i] & ~taken)[0]
            if len(cand) == 0:
                break
            c, pos = score.insertions(inst, i, self.path, cand)
            if warp and self.bundle:  # bid warping: never bid above the last bid taken
                c = np.minimum(c, self.y[self.bundle[-1]])
            h = beats(c, i, self.y[cand], self.z[cand]) & (c > 0) & np.isfinite(c)
            if not h.any():
                break
            k = int(np.where(h, c, -np.inf).argmax())  # first on ties
            j = int(cand[k])
            self.path.insert(int(pos[k]), j)
            self.bundle.append(j)
            self.y[j], self.z[j] = c[k], i

    def message(self, now: float) -> Message:
        self.s[self.i] = now
        return Message(self.i, self.y.copy(), self.z.copy(), self.s.copy())

    def receive(self, messages: list[Message], now: float) -> None:
        """Phase 2: Table 1 for every neighbour's message, then timestamps, then release."""
        i = self.i
        s_before = self.s.copy()  # the rules compare with the timestamps before this round
        for msg in sorted(messages, key=lambda mm: mm.sender):
            self._table1(msg, s_before)
        for msg in messages:
            self.s = np.maximum(self.s, msg.s)
        for msg in messages:
            self.s[msg.sender] = now
        self.s[i] = now
        self._release()

    def _table1(self, msg: Message, s_i: np.ndarray) -> None:
        i, k = self.i, msg.sender
        yk, zk, sk = msg.y, msg.z, msg.s
        yi, zi = self.y, self.z
        safe = lambda z: np.where(z == NONE, 0, z)  # noqa: E731  (masked below where NONE)
        newer_zk = (zk != NONE) & (sk[safe(zk)] > s_i[safe(zk)])  # s_km > s_im, m = z_kj
        newer_zi = (zi != NONE) & (sk[safe(zi)] > s_i[safe(zi)])  # s_kn > s_in, n = z_ij
        older_zk = (zk != NONE) & (s_i[safe(zk)] > sk[safe(zk)])  # s_im > s_km
        k_beats_i = beats(yk, zk, yi, zi)
        i_none, k_none = zi == NONE, zk == NONE
        i_is_i, i_is_k = zi == i, zi == k
        i_other = ~i_none & ~i_is_i & ~i_is_k
        update = np.zeros(self.m, dtype=bool)
        reset = np.zeros(self.m, dtype=bool)

        s_k = zk == k  # sender thinks it wins
        update |= s_k & i_is_i & k_beats_i
        update |= s_k & i_is_k
        update |= s_k & i_other & (newer_zi | k_beats_i)
        update |= s_k & i_none

        s_i_ = zk == i  # sender thinks the receiver wins
        reset |= s_i_ & i_is_k
        reset |= s_i_ & i_other & newer_zi

        s_m = ~k_none & (zk != k) & (zk != i)  # sender thinks a third agent m wins
        update |= s_m & i_is_i & newer_zk & k_beats_i
        update |= s_m & i_is_k & newer_zk
        reset |= s_m & i_is_k & ~newer_zk
        same_m = s_m & (zi == zk)
        update |= same_m & newer_zk
        n_other = s_m & i_other & (zi != zk)
        upd_n = n_other & ((newer_zk & newer_zi) | (newer_zk & k_beats_i))
        update |= upd_n
        reset |= n_other & ~upd_n & newer_zi & older_zk
        update |= s_m & i_none & newer_zk

        update |= k_none & i_is_k
        update |= k_none & i_other & newer_zi
        # (k none, i none / i wins: leave)

        reset &= ~update
        self.y = np.where(update, yk, np.where(reset, 0.0, yi))
        self.z = np.where(update, zk, np.where(reset, NONE, zi))

    def _release(self) -> None:
        i = self.i
        lost = next((p for p, j in enumerate(self.bundle) if self.z[j] != i), None)
        if lost is None:
            return
        dropped = self.bundle[lost:]
        for j in dropped[1:]:
            if self.z[j] == i:
                self.y[j], self.z[j] = 0.0, NONE
        self.bundle = self.bundle[:lost]
        gone = set(dropped)
        self.path = [j for j in self.path if j not in gone]


def comm_graph(positions: np.ndarray, comm_range: float | None) -> tuple[np.ndarray, int]:
    """Neighbour matrix [n, n] (no self loops) and the graph's diameter (largest hop
    distance within a component; 0 for one agent)."""
    n = len(positions)
    if comm_range is None or comm_range <= 0:
        adj = ~np.eye(n, dtype=bool)
        return adj, 1 if n > 1 else 0
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    adj = (d <= comm_range) & ~np.eye(n, dtype=bool)
    hops = shortest_path(csr_matrix(adj.astype(float)), unweighted=True, directed=False)
    finite = hops[np.isfinite(hops)]
    return adj, int(finite.max()) if len(finite) else 0


@dataclass
class CBBAResult:
    paths: list[list[int]]
    rounds: int
    messages: int
    converged: bool
    agents: list[CBBAAgent]


def round_cap(n: int, m: int, diameter: int) -> int:
    return 2 * (m * n + 1) * (diameter + 1)


def cbba(
    inst: Instance,
    score: PathScore,
    bundle_limit: int | None = None,
    comm_range: float | None = None,
    warp: bool = False,
) -> CBBAResult:
    n, m = inst.n, inst.m
    limit = m if bundle_limit is None else bundle_limit
    adj, diameter = comm_graph(inst.positions, comm_range)
    agents = [CBBAAgent(i, n, m) for i in range(n)]
    quiet, rounds, messages = 0, 0, 0
    cap = round_cap(n, m, diameter)
    while rounds < cap:
        rounds += 1
        before = [a.state() for a in agents]
        for a in agents:
            a.build(inst, score, limit, warp)
        outbox = [a.message(float(rounds)) for a in agents]
        messages += n
        for a in agents:
            a.receive([outbox[k] for k in np.nonzero(adj[a.i])[0]], float(rounds))
        changed = any(a.state() != b for a, b in zip(agents, before))
        quiet = 0 if changed else quiet + 1
        if quiet >= diameter + 1:
            break
    return CBBAResult([list(a.path) for a in agents], rounds, messages, quiet >= diameter + 1, agents)


class CBBAPolicy(PlanPolicy):
    """CBBA for the whole team in-process (plan), or one robot's side of it over ROS
    (start_exchange: the robots that run CBBA agree through /cbba/bids)."""

    name = "cbba"
    options = CBBA_OPTIONS
    exchange_topic = BIDS.name

    @staticmethod
    def check_payload(sender: str, payload: dict) -> None:
        parse_bids(sender, payload)

    def __init__(
        self, score: str = "tdr", lam: float = 0.95, bundle_limit: int = 0, comm_range: float = 0.0, warp: bool = False
    ):
        self.score = PathScore(score, lam)
        self.bundle_limit = bundle_limit or None
        self.comm_range = comm_range or None
        self.replan_every_visit = self.comm_range is not None
        self.warp = warp
        super().__init__()

    def plan(self, inst: Instance) -> list[list[int]]:
        result = cbba(inst, self.score, self.bundle_limit, self.comm_range, self.warp)
        self.stats.talk(getattr(self, "planning_env", 0), result.messages, result.rounds)
        self.stats.extra["converged"] = self.stats.extra.get("converged", True) and result.converged
        self.converged = result.converged
        self.last = result
        return result.paths

    def start_exchange(self, view, ego, names, talking):
        """A consensus when this robot must plan at this tick (its first tick, or the
        world departed from the plan), among the team's robots that talk, in team order:
        the rows the in-process TeamPolicy gives its CBBA policy, so a lockstep ROS team
        plans exactly as `afford solve --team`."""
        if not self.needs_plan(view, 0):
            return None
        agents = [n for n in names if n in talking or n == names[ego]]
        return CBBAExchange(self, view, names, agents, names[ego])


class CBBASession:
    """One agent's side of the synchronous rounds of cbba(), driven by messages (how a
    robot node runs CBBA over /cbba/bids). next_message() starts a round (bundle
    construction) and gives the message to send; finish_round(messages of that round from
    every other participant) runs consensus and says whether the run is over.

    Each message carries whether its sender's state changed in the round before, so the
    termination rule of cbba() (no agent changed for D + 1 rounds) is decided one round
    late; the agent then returns to its state after the last counted round, which is
    exactly where cbba() stops (its extra bundle construction is undone)."""

    def __init__(
        self, inst: Instance, ego: int, score: PathScore, bundle_limit: int | None = None,
        comm_range: float | None = None, warp: bool = False,
    ):  # fmt: skip
        import copy

        self._copy = copy.deepcopy
        self.inst, self.score, self.warp = inst, score, warp
        self.limit = inst.m if bundle_limit is None else bundle_limit
        self.adj, self.diameter = comm_graph(inst.positions, comm_range)
        self.agent = CBBAAgent(ego, inst.n, inst.m)
        self.cap = round_cap(inst.n, inst.m, self.diameter)
        self.round = self.quiet = self.rounds = 0
        self.changed = True
        self.done = self.converged = False
        self._snapshot = self._copy(self.agent)

    def next_message(self) -> Message:
        self.round += 1
        self._before = self.agent.state()
        self.agent.build(self.inst, self.score, self.limit, self.warp)
        msg = self.agent.message(float(self.round))
        msg.changed = self.changed
        return msg

    def finish_round(self, messages: dict[int, Message]) -> bool:
        """messages: sender index -> its message of this round (every other participant)."""
        if self.round > 1:
            someone = self.changed or any(m.changed for m in messages.values())
            self.quiet = 0 if someone else self.quiet + 1
            if self.quiet >= self.diameter + 1 or self.round - 1 >= self.cap:
                self.agent = self._snapshot
                self.done, self.converged, self.rounds = True, self.quiet >= self.diameter + 1, self.round - 1
                return True
        neighbours = [messages[k] for k in np.nonzero(self.adj[self.agent.i])[0]]
        self.agent.receive(neighbours, float(self.round))
        self.changed = self.agent.state() != self._before
        self._snapshot = self._copy(self.agent)
        return False

    def winners(self) -> np.ndarray:
        return self.agent.z.copy()


# --------------------------------------------------------------------------- over ROS

PAYLOAD_KEYS = ("agents", "tasks", "y", "z", "s", "changed")


def bids_payload(agents: list[str], tasks, msg: Message) -> dict:
    """One agent's round message as the JSON payload of /cbba/bids (winners by name)."""
    return {
        "agents": list(agents),
        "tasks": [int(t) for t in tasks],
        "y": [float(v) for v in msg.y],
        "z": [agents[k] if k >= 0 else "" for k in np.asarray(msg.z).tolist()],
        "s": [float(v) for v in msg.s],
        "changed": bool(msg.changed),
    }


def parse_bids(sender: str, d) -> dict:
    """Check a /cbba/bids payload from `sender`; z becomes indices into the sender's own
    agents list (-1 for none). ValueError names what is wrong."""
    if not isinstance(d, dict) or set(d) != set(PAYLOAD_KEYS):
        raise ValueError(f"{sender}: expected the keys {sorted(PAYLOAD_KEYS)}")
    agents, tasks = d["agents"], d["tasks"]
    if not (isinstance(agents, list) and all(isinstance(a, str) for a in agents) and sender in agents):
        raise ValueError(f"{sender}: agents must list names, the sender among them")
    m = len(tasks) if isinstance(tasks, list) else -1
    if not (m >= 0 and isinstance(d["y"], list) and len(d["y"]) == m and isinstance(d["z"], list) and len(d["z"]) == m):
        raise ValueError(f"{sender}: y and z need one entry per task")
    if not (isinstance(d["s"], list) and len(d["s"]) == len(agents)):
        raise ValueError(f"{sender}: s needs one timestamp per agent")
    try:
        y = np.array(d["y"], dtype=float)
        s = np.array(d["s"], dtype=float)
        z = np.array([agents.index(n) if n else -1 for n in d["z"]], dtype=np.int64)
    except (ValueError, TypeError):
        raise ValueError(f"{sender}: bad bid values or a winner that is not an agent") from None
    if not (np.isfinite(y).all() and np.isfinite(s).all()):
        raise ValueError(f"{sender}: non-finite bid or timestamp")
    return {"agents": agents, "tasks": tasks, "y": y, "z": z, "s": s, "changed": bool(d["changed"])}


class CBBAExchange(Exchange):
    """One robot's consensus at one tick: a CBBASession over the participants' payloads,
    whose plan (this robot's path and every task's winner) the policy adopts at the end.
    A consensus that ends because teammates fell silent keeps this robot's own bundle as
    it stands and makes the policy re-plan at every visit."""

    def __init__(self, policy: CBBAPolicy, view, names: list[str], agents: list[str], me: str):
        self.policy, self.view, self.participants, self.me = policy, view, agents, me
        self.rows = [names.index(a) for a in agents]
        self.session = CBBASession(
            instance_of(view, 0, self.rows), agents.index(me), policy.score, policy.bundle_limit,
            policy.comm_range, policy.warp,
        )  # fmt: skip
        self._notes: list[str] = []

    @property
    def round(self) -> int:
        return self.session.round

    def outgoing(self) -> dict:
        return bids_payload(self.participants, self.session.inst.tasks, self.session.next_message())

    def incoming(self, payloads: dict[str, dict]) -> bool:
        parsed = {name: parse_bids(name, p) for name, p in payloads.items()}
        tasks = self.session.inst.tasks.tolist()
        odd = [a for a, d in parsed.items() if d["agents"] != self.participants or d["tasks"] != tasks]
        if odd:
            self._notes.append(f"{odd[0]} plans with other agents or targets; using its bids anyway")
        index = self.participants.index
        messages = {index(a): Message(index(a), d["y"], d["z"], d["s"], d["changed"]) for a, d in parsed.items()}
        return self.session.finish_round(messages)

    def take_notes(self) -> list[str]:
        notes, self._notes = self._notes, []
        return notes

    def finish(self, heard_everyone: bool) -> None:
        s, policy = self.session, self.policy
        tasks = s.inst.tasks
        ego_row = self.rows[s.agent.i]
        owner = {int(tasks[j]): self.rows[int(w)] for j, w in enumerate(s.winners()) if w != NONE}
        every_visit = policy.replan_every_visit or not s.converged
        policy.adopt(self.view, 0, {ego_row: [int(tasks[j]) for j in s.agent.path]}, owner, every_visit)
        policy.stats.talk(0, s.rounds * len(self.participants), s.rounds)
