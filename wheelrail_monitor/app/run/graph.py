"""``run``'s default mode: every node its own OS process under the supervisor.

Start the processes, wait until the graph is connected (as the supervisor sees the topics,
then as the estimation nodes report their matched endpoints), start the scenario clock or
the bag player, watch until the scenario or the bag has ended, stop everything, summarise.
``docs/ros_interface.md`` ("run waits for them"), ``docs/failure.md``.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any, TextIO

from rclpy.node import Node
from std_srvs.srv import Trigger

from wheelrail_monitor.app.run.domain import ForeignPublisher, ForeignWatch
from wheelrail_monitor.app.run.plan import RECORD_EXCLUDE, REPLAY_TOPICS, RunPlan, end_grace, interrupted_by
from wheelrail_monitor.app.run.view import (
    SPIN_STEP,
    VIEW_NODE,
    LiveView,
    print_summary,
    spin_until,
    view_node,
    write_plot,
)
from wheelrail_monitor.errors import GraphError
from wheelrail_monitor.interface import (
    AXLE_LOAD,
    ESTIMATE,
    ESTIMATE_STAMPED,
    IMU,
    JOINT_STATES,
    NODES,
    RESIDUAL_RMS,
    RESIDUALS,
    SPEED,
    TORQUE,
    TORQUE_CMD,
    TRACTION_MODE,
    TRUE_ADHESION,
    diagnostic_name,
)
from wheelrail_monitor.ros.node import make_executor
from wheelrail_monitor.ros.service import call_idempotent
from wheelrail_monitor.ros.supervisor import NEVER, Graph, NodeSpec, RestartPolicy

__all__ = [
    "run_graph",
    "SignalAwareExecutor",
    "node_of_command",
    "node_specs",
    "player_spec",
    "restart_policy",
    "replay_subscribers",
    "connection_checks",
    "link_expectations",
    "unmet_links",
    "REPLAY_TOPICS",
    "REPLAY_READERS",
    "replay_readers",
    "SIM_START",
]

#: The simulator's service that starts the scenario clock.
SIM_START = "/wheelset_sim/start"
#: The topics ``--replay`` plays.
#: The nodes (as the graph names them) that read each played topic in ``--replay`` (the live
#: view is ``run`` itself); :func:`replay_readers` adds the at-limit estimator's.
REPLAY_READERS: dict[str, tuple[str, ...]] = {
    IMU: ("kalman_bank",),
    SPEED: ("kalman_bank",),
    TORQUE: ("fis_estimator",),
    TORQUE_CMD: ("fis_estimator",),
    TRUE_ADHESION: (VIEW_NODE,),
}
#: What ``fis_estimator`` reads besides with ``estimator: limit``.
_LIMIT_READERS: dict[str, tuple[str, ...]] = {
    SPEED: ("fis_estimator",),
    JOINT_STATES: ("fis_estimator",),
    TRACTION_MODE: ("fis_estimator",),
    AXLE_LOAD: ("fis_estimator",),
}


def replay_readers(plan: RunPlan) -> dict[str, tuple[str, ...]]:
    """The readers of each topic ``--replay`` plays (only the topics the bag has)."""
    out = {t: REPLAY_READERS.get(t, ()) for t in plan.replay_topics}
    if plan.estimator == "limit":
        for t, readers in _LIMIT_READERS.items():
            if t in out:
                out[t] = (*out[t], *readers)
    return out


def restart_policy(plan: RunPlan, node: str) -> RestartPolicy:
    """Restart policy of a node of ``run`` (``--restart``, ``--max-restarts``).

    The simulator is never restarted: a new one would start the scenario, and the graph's
    clock, again from t = 0 (docs/failure.md); its death ends the run with status 1.
    """
    if node == "wheelset_sim" or plan.restart == "never":
        return NEVER
    # a short first back-off: the estimate is back about 2.5 s after a kill (process start-up
    # ~1.3 s, discovery, a residual window of 1 s), a crash loop still backs off to 5 s
    return RestartPolicy(mode="on-failure", max_restarts=plan.max_restarts, backoff=0.2)


def node_specs(plan: RunPlan) -> list[NodeSpec]:
    """The node processes (and the recorder) of the run; the player comes in a second step."""
    specs = [
        NodeSpec.from_script(
            n,
            n,
            NODES[n].module,
            params_files=plan.all_params_files(),
            required=(n == "wheelset_sim"),
            restart=restart_policy(plan, n),
        )
        for n in plan.nodes
    ]
    if plan.record_dir is not None:
        # The graph runs on simulated time (the simulator's or the player's /clock): log times
        # come from /clock from the very first message on.
        cmd = [
            sys.executable,
            "-m",
            "wheelrail_monitor",
            "record",
            "-o",
            str(plan.record_dir),
            "--all",
            "--exclude",
            RECORD_EXCLUDE,
            "--use-sim-time",
        ]
        if plan.force:
            cmd.append("--force")
        specs.append(NodeSpec("recorder", cmd, restart=NEVER, required=False, patient=True))
    return specs


def node_of_command(cmdline: Sequence[str]) -> str | None:
    """Which node of :data:`~wheelrail_monitor.interface.NODES` a process runs, from its command
    line (``/proc/<pid>/cmdline``): its console script (``.../fis_estimator``, what ``run``
    starts) or ``python -m <module>``; None for any other process."""
    head = [Path(c).name for c in cmdline[:2]]
    for name, info in NODES.items():
        if name in head or info.module in cmdline:
            return name
    return None


def replay_subscribers(plan: RunPlan) -> dict[str, int]:
    """Subscriptions each played topic's publisher must have matched before ``--replay`` plays.

    The readers of :func:`replay_readers`, plus the recorder of ``--record`` on every topic
    (it subscribes once the player's publishers appear). Someone else's subscriber (an echo)
    is welcome but not waited for.
    """
    rec = 1 if plan.record_dir is not None else 0
    return {t: len(readers) + rec for t, readers in replay_readers(plan).items()}


def player_spec(plan: RunPlan) -> NodeSpec:
    """The bag player of ``--replay``: started once the estimation nodes are connected.

    It plays only once its own publishers have matched :func:`replay_subscribers` (a reliable
    or best-effort message published before a subscription is matched is lost to it: the
    estimates of the first seconds would be missing), then waits ``--delay`` 0.5 s more.
    """
    expect = [f"{t}={n}" for t, n in replay_subscribers(plan).items() if n > 0]
    cmd = [
        sys.executable,
        "-m",
        "wheelrail_monitor",
        "play",
        str(plan.replay_bag),
        "--clock",
        "--wait-for-subscribers",
        "30",
        "--expect-subscribers",
        *expect,
        "--delay",
        "0.5",
        "--topics",
        *plan.replay_topics,  # what the bag has of REPLAY_TOPICS
    ]
    if plan.speedup:
        cmd += ["--rate", str(plan.speedup)]
    return NodeSpec("player", cmd, restart=NEVER, required=True)


def connection_checks(plan: RunPlan) -> dict[str, tuple[int, int]]:
    """Topic -> (publishers, subscribers) the supervisor must see before anything else."""
    rec = 1 if plan.record_dir is not None else 0
    if plan.replay_bag is not None:  # before the player starts: the estimation nodes must already listen
        return {
            RESIDUALS: (1, 1),
            RESIDUAL_RMS: (1, 1),
            ESTIMATE: (1, 1),
            IMU: (0, 1),
            SPEED: (0, 1),
            TORQUE: (0, 1),
        }
    return {
        RESIDUALS: (1, 1 + rec),
        RESIDUAL_RMS: (1, 1 + rec),
        ESTIMATE: (1, 1 + rec),
        IMU: (1, 1 + rec),
        JOINT_STATES: (1, 1 + rec),
        SPEED: (1, 2 + rec),
        TORQUE_CMD: (1, 2 + rec),
        TORQUE: (1, 1 + rec),
    }


def link_expectations(*, replay: bool, record: bool) -> dict[str, dict[str, int]]:
    """The matched endpoints each estimation node must report before the scenario (or the
    replay) starts: diagnostic status name -> {value key: minimum count}.

    See :meth:`wheelrail_monitor.ros.node.GraphNode.watch_links`. Each output must be
    matched with its reader downstream (and the recorder of ``--record``), each input with its
    publisher; in ``--replay`` the inputs come from the player, which checks its own matches.
    ``record``: a recorder reads every output too.
    """
    rec = 1 if record else 0
    kalman, rms, adhesion = (diagnostic_name(n) for n in ("kalman_bank", "residual_rms", "fis_estimator"))
    expect = {
        kalman: {f"matched subscriptions {RESIDUALS}": 1 + rec},
        rms: {
            f"matched publishers {RESIDUALS}": 1,
            f"matched subscriptions {RESIDUAL_RMS}": 1 + rec,
        },
        adhesion: {
            f"matched publishers {RESIDUAL_RMS}": 1,
            f"matched subscriptions {ESTIMATE}": 1 + rec,
            f"matched subscriptions {ESTIMATE_STAMPED}": 1 + rec,
        },
    }
    if not replay:
        expect[kalman].update({f"matched publishers {IMU}": 1, f"matched publishers {SPEED}": 1})
        expect[adhesion][f"matched publishers {TORQUE}"] = 1
        # the at-limit path's inputs (fis_estimator's estimator: limit); /traction/mode goes out on change only
        expect[adhesion].update({k: 1 for k in _LIMIT_LINKS})
    return expect


#: Links of fis_estimator's at-limit path: expected only while it reports ``estimator: limit``.
_LIMIT_LINKS = tuple(f"matched publishers {t}" for t in (JOINT_STATES, SPEED, TRACTION_MODE))


def unmet_links(seen: dict[str, dict[str, str]], expect: dict[str, dict[str, int]]) -> list[str]:
    """The links of ``expect`` that the diagnostics ``seen`` do not (yet) show matched."""
    unmet = []
    for name, want in expect.items():
        have = seen.get(name)
        if have is None:
            unmet.append(f"no diagnostics from '{name}'")
            continue
        for key, n in want.items():
            if key in _LIMIT_LINKS and have.get("estimator", "limit") != "limit":
                continue
            try:
                got = int(have.get(key, "-1"))
            except ValueError:
                got = -1
            if got < n:
                unmet.append(f"{name}: {key} is {'unknown' if got < 0 else got} (need {n})")
    return unmet


def _missing_reader(node: Node, topic: str, reader: str) -> list[str]:
    """``[what is missing]`` until node ``reader`` has a subscription on ``topic`` (as seen from here)."""
    if any(i.node_name == reader for i in node.get_subscriptions_info_by_topic(topic)):
        return []
    return [f"{reader} did not subscribe to {topic}"]


def _start_sim(node: Node, executor: Any, timeout: float = 10.0) -> None:
    """Call the simulator's ``~/start`` service (the scenario clock starts)."""
    cli = node.create_client(Trigger, SIM_START)
    spin_until(
        executor,
        lambda: [] if cli.service_is_ready() else ["service"],
        timeout=timeout,
        error=f"the simulator's {SIM_START} service did not appear",
    )
    # re-sent until answered: a request sent before discovery has matched the endpoints is lost
    if call_idempotent(executor, cli, Trigger.Request(), timeout=timeout) is None:
        raise GraphError(f"the simulator did not answer {SIM_START} within {timeout:g} s")
    node.destroy_client(cli)


def _missing_text(plan: RunPlan) -> str:
    """What the bag of ``--replay`` lacks that an estimate needs (for the last line)."""
    if plan.replay_bag is None:
        return ""
    have = set(plan.replay_topics)
    needs = []
    if not have & {TORQUE, TORQUE_CMD}:
        needs.append(f"a torque ({TORQUE} or {TORQUE_CMD})")
    if plan.estimator == "limit":
        lacking = [t for t in (JOINT_STATES, TRACTION_MODE) if t not in have]
        if lacking:
            needs.append(
                f"{' and '.join(lacking)} (fis_estimator's estimator: limit reads them; estimator: fis does not)"
            )
    if needs:
        return f": the bag has no {'; no '.join(needs)}"
    return ": the bag has every input the estimator reads; fis_estimator's /diagnostics say why it withheld them"


class SignalAwareExecutor:
    """An executor whose ``spin_once`` turns what a stop signal broke into the signal's
    ``KeyboardInterrupt``.

    The graph's handlers raise ``KeyboardInterrupt`` in the main thread wherever it is. Inside
    the ``EventsExecutor``, that may be in the middle of converting a taken message to Python
    (the message class's constructor is Python code): the conversion then fails and pybind11
    raises ``Unable to convert call argument '0' of type 'object' to Python object`` instead,
    the interrupt lost (seen in two full-suite runs of ``test_run_safety``'s SIGTERM test). A failure of
    ``spin_once`` after the graph received a signal is therefore that signal's interrupt; any
    other failure is raised as it is. Everything else is the wrapped executor's.
    """

    def __init__(self, executor: Any, graph: Graph) -> None:
        self._executor = executor
        self._graph = graph

    def spin_once(self, timeout_sec: float | None = None) -> None:
        try:
            self._executor.spin_once(timeout_sec=timeout_sec)
        except KeyboardInterrupt:
            raise
        except Exception as exc:
            sig = self._graph.signal_received
            if sig is None:
                raise
            raise KeyboardInterrupt(f"received {sig.name}") from exc

    def __getattr__(self, name: str) -> Any:
        return getattr(self._executor, name)


def run_graph(plan: RunPlan, out: TextIO = sys.stdout) -> int:
    """Run the graph as separate processes; returns the exit status.

    0; 1 if a node died (and was not restarted) or a foreign publisher appeared on the graph's
    topics; 128 + the signal number (130, 143) if Ctrl-C or SIGTERM ended the run: the graph is
    stopped, then the summary (and the plot of ``--record``) is written as at a normal end.
    """
    replay = plan.replay_bag is not None
    end_name = "player" if replay else "wheelset_sim"
    code = 0
    with view_node(plan) as (ctx, node):
        view = LiveView(node, plan, out)
        graph = Graph(node_specs(plan), domain_id=plan.domain_id)
        ex = SignalAwareExecutor(make_executor(ctx), graph)
        ex.add_node(node)
        player = Graph([player_spec(plan)], domain_id=plan.domain_id) if replay else None
        ender = player if player is not None else graph

        def restarts(name: str) -> int:
            st = graph.status().get(name)
            return st.restarts if st is not None else 0

        watch = ForeignWatch(node, plan.domain_id, replay=replay, restarts=restarts)
        foreign: str | None = None
        stopped_by: signal.Signals | None = None
        try:
            graph.start()
            graph.wait_until_connected(connection_checks(plan), timeout=60.0)
            # Start only once every endpoint between the nodes is matched, as the nodes report it.
            expect = link_expectations(replay=replay, record=plan.record_dir is not None)
            spin_until(
                ex,
                watch.guard(lambda: unmet_links(view.diag_values, expect)),
                timeout=30.0,
                error="the graph's endpoints are not matched after {timeout:g} s: {missing}",
            )
            if player is not None:
                # The player counts matched subscriptions, not whose: an echo could stand in for
                # a reader of ours, so first make sure ours are on the graph.
                for topic, readers in replay_readers(plan).items():
                    for reader in readers:
                        spin_until(
                            ex,
                            watch.guard(partial(_missing_reader, node, topic, reader)),
                            timeout=30.0,
                            error="{missing} within {timeout:g} s",
                        )
                player.start()
            else:
                _start_sim(node, ex)
            while True:
                ex.spin_once(timeout_sec=SPIN_STEP)
                st = ender.status()[end_name]
                if st.state in ("done", "failed", "stopped"):
                    break
                failure = graph.failure() or (player.failure() if player is not None else None)
                if failure is not None:
                    raise GraphError(failure.describe())
                watch.ensure_alone()
            if ender.status()[end_name].state != "done":  # died: reported by the supervisor, exit 1
                out.write(
                    f"error: {end_name} ended with status {ender.status()[end_name].returncode}; "
                    "the run is incomplete\n"
                )
                code = 1
            deadline = time.monotonic() + end_grace(plan)
            while time.monotonic() < deadline:  # the last estimates of the scenario
                ex.spin_once(timeout_sec=SPIN_STEP)
        except ForeignPublisher as exc:  # a second graph on the domain: the estimates mix
            foreign = str(exc)
            sys.stderr.write(f"wheelrail-monitor run: ERROR: {foreign}\n")
            sys.stderr.flush()
            code = 1
        except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM: stop, then the summary as at the end
            stopped_by = interrupted_by(exc)
            code = 128 + int(stopped_by)
        finally:
            if player is not None:
                player.stop()
            graph.stop()
            ex.remove_node(node)
            ex.shutdown(timeout_sec=1.0)
        if stopped_by is not None:
            out.write(f"stopped by {stopped_by.name} at t = {view.t:.1f} s: the run is incomplete\n")
        until = view.t if stopped_by is not None else None
        print_summary(view.summary(until=until), out, estimates=view.messages, published=view.published(until=until))
        if plan.plot_path is not None:
            write_plot(view, plan.plot_path)
            out.write(f"bag: {plan.record_dir}/   plot: {plan.plot_path}\n")
        for e in graph.exits():
            if e.failed:
                out.write(f"note: {e.describe().splitlines()[0]}\n")
        gave_up = sorted({e.name for e in graph.exits() if e.action == "gave-up"})
        if gave_up:
            out.write(f"error: node(s) {', '.join(gave_up)} died and were not restarted\n")
            code = code if stopped_by is not None else 1
        if view.messages == 0 and foreign is None and stopped_by is None:
            raise GraphError("the graph ran but no adhesion estimate was received" + _missing_text(plan))
    return code
