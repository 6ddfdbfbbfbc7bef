"""The `clarify` command. Heavy layers are imported inside each subcommand, so `simulate`
never loads torch and `serve` loads the model once, in the service's lifespan."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def _is_file(text: str) -> bool:
    try:
        return Path(text).is_file()
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte
        return False


def _simulate(args: argparse.Namespace) -> int:
    import numpy as np

    import inference as inf
    from inference.simulate import true_tree

    domain = inf.load_domain(args.domain)
    inline = args.true.lstrip().startswith(("{", "["))
    true_file = not inline and _is_file(args.true)
    if isinstance(domain.hypotheses, inf.ExplicitSpace) and not inline and not true_file:
        person = true_tree(domain, args.true)
    else:
        text = Path(args.true).read_text(encoding="utf-8") if true_file else args.true
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as exc:
            raise inf.DomainError(
                "--true", f"line {exc.lineno} column {exc.colno}", f"invalid JSON: {exc.msg}"
            ) from exc
        except RecursionError:
            raise inf.DomainError("--true", "", "JSON nested too deeply to be a tree") from None
        person = inf.SimulatedPerson(inf.parse_tree(domain, raw, source="--true"))
    model = inf.UserModel(
        beta=args.beta, alpha=args.alpha, feature_likelihood=args.feature_likelihood
    )
    policy = inf.make_policy(args.policy, threshold=args.threshold, cost=args.cost)
    trace = inf.run_episode(
        domain, person, policy, np.random.default_rng(args.seed), user_model=model
    )
    trace.write_json(args.out)
    print(f"domain {domain.name}, true preference {person.tree.name!r}, policy {policy.name}")
    for i, step in enumerate(trace.steps, 1):
        moved = (
            f"moved to {step.human_placement}"
            if step.human_placement != step.robot_placement
            else "accepted"
        )
        line = f"{i:2d}. {step.object}: robot {step.robot_placement}, {moved}"
        if step.question is not None and step.answer is not None:
            value = step.answer.value
            shown = sorted(value) if isinstance(value, frozenset) else value
            line += f"; asked {step.question.kind} (gain {step.question_gain:.3f}) -> {shown}"
        print(line)
    top = sorted(trace.final_posterior, key=lambda kv: -kv[1])[:3]
    print(
        f"{trace.corrections} corrections, {trace.questions} questions; top: "
        + ", ".join(f"{name} {p:.3f}" for name, p in top)
    )
    print(f"trace written to {args.out}")
    return 0


def _serve(args: argparse.Namespace) -> int:
    from dialogue.service.settings import Settings

    overrides: dict[str, Any] = {"host": args.host, "port": args.port}
    if args.database:
        overrides["database_url"] = args.database
    if args.domains:
        overrides["domains"] = [Path(p) for p in args.domains]
    if args.no_model:
        overrides["load_model"] = False
    if args.trusted_proxy:
        overrides["trusted_proxies"] = args.trusted_proxy
    if args.workers is not None:
        overrides["workers"] = args.workers
    settings = Settings(**overrides)
    if settings.workers > 1:
        return _serve_workers(settings, overrides, args.log_level)
    started = None
    if settings.load_model and settings.model_process:
        # Started before the service's own imports, so that the model loads beside them.
        from dialogue.model.process import ModelProcess

        started = ModelProcess(
            threads=settings.model_threads,
            dtype=settings.model_dtype,
            factory=settings.model_factory,
        )
    try:
        import functools

        from dialogue.service.app import create_app, load_language
        from dialogue.service.server import run

        app = create_app(settings, model_loader=functools.partial(load_language, started=started))
        print(
            f"Clarify on http://{settings.host}:{settings.port}/ "
            f"(database {settings.database_url})",
            flush=True,
        )
        run(app, settings, args.log_level)
    finally:
        if started is not None:
            started.close()
    return 0


def _serve_workers(settings: Any, overrides: dict[str, Any], log_level: str) -> int:
    """N worker processes on one port (uvicorn's supervisor), one model process for all of
    them behind a Unix socket in a private directory, and /metrics summed over the workers.
    The workers read their settings from the environment: the flags go there first."""
    import os
    import secrets
    import shutil
    import tempfile

    from dialogue.service.app import create_app

    create_app(settings)  # the checks a bad configuration fails, once, before any worker
    private = Path(tempfile.mkdtemp(prefix="clarify-serve-"))  # mode 0700
    env = {f"CLARIFY_{k.upper()}": _env_value(v) for k, v in overrides.items()}
    metrics_dir = private / "metrics"
    metrics_dir.mkdir()
    env["PROMETHEUS_MULTIPROC_DIR"] = str(metrics_dir)
    model = None
    if settings.load_model and settings.model_process:
        from dialogue.model.process import ModelProcess

        key = secrets.token_bytes(32)
        socket_path = str(private / "model.sock")
        model = ModelProcess(
            threads=settings.model_threads,
            dtype=settings.model_dtype,
            factory=settings.model_factory,
            listen=socket_path,
            authkey=key,
        )
        model.supervise()
        env["CLARIFY_MODEL_SOCKET"] = socket_path
        env["CLARIFY_MODEL_AUTHKEY"] = key.hex()
    os.environ.update(env)
    try:
        from dialogue.service.server import run_workers

        print(
            f"Clarify on http://{settings.host}:{settings.port}/ with {settings.workers} "
            f"workers (database {settings.database_url})",
            flush=True,
        )
        run_workers(settings, log_level)
    finally:
        if model is not None:
            model.close()
        shutil.rmtree(private, ignore_errors=True)
    return 0


def _env_value(value: Any) -> str:
    if isinstance(value, list):
        return json.dumps([str(v) for v in value])
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _chat(args: argparse.Namespace) -> int:
    """The service's loop in the terminal: same turns, same parser, same log."""
    import uuid

    import inference as inf
    from dialogue.sessions import turns
    from dialogue.sessions.language import Language
    from dialogue.sessions.session import Session, SessionError, SessionSettings, creation_event
    from dialogue.store.sql import EventStore

    domain = inf.load_domain(args.domain)
    if args.no_model:
        language = Language(None)
    else:
        from dialogue.model.torch_backend import load_serving_model

        print("loading the language model...", flush=True)
        language = Language(load_serving_model())
    settings = SessionSettings(policy=args.policy, cost=args.cost)
    first = creation_event(domain, settings)
    session = Session.replay(uuid.uuid4().hex, [first])
    first.belief = session.last_belief
    store = EventStore(args.database) if args.database else None
    turn = turns.begin(session)
    if store is not None:
        store.create(session.id, None, domain.name, [first, *turn.events])
    print(f"Session {session.id} on {domain.name}. Type 'quit' to stop, 'belief' to see it.")
    while True:
        for reply in turn.replies:
            print(f"robot> {reply.text}")
        session = turn.session
        if session.done:
            return 0
        try:
            text = input("you> ").strip()
        except EOFError:
            print()
            return 0
        if text in ("quit", "exit"):
            return 0
        if text == "belief":
            from dialogue.sessions.session import belief_summary

            for name, p in belief_summary(session.belief)["bars"]:
                print(f"  {p:6.3f}  {name}")
            turn = turns.Turn(session)
            continue
        try:
            turn = turns.chat(session, text, language)
        except (SessionError, inf.InferenceError) as exc:
            print(f"robot> I can't do that: {exc}")
            turn = turns.Turn(session)
            continue
        if store is not None and turn.events:
            store.append(session.id, turn.events, session.seq)


def _hash_key(args: argparse.Namespace) -> int:
    from dialogue.service.security import hash_key

    print(hash_key(args.key))
    return 0


def _eval(args: argparse.Namespace, rest: list[str]) -> int:
    if args.what != "parse":
        raise ValueError(f"unknown evaluation {args.what!r}; try 'clarify eval parse'")
    from evals.parse_eval import main as parse_main

    return parse_main(rest)


def _experiment(args: argparse.Namespace, rest: list[str]) -> int:
    from evals.experiment import main as experiment_main

    return experiment_main(rest)


def _train_parser(args: argparse.Namespace) -> int:
    """Regenerate the templated dev answers and refit the parser's calibration (not run by
    setup or CI; the result is committed with its provenance)."""
    from dialogue.parsing.training.fit import main as fit_main
    from dialogue.parsing.training.synth import main as synth_main

    work = Path(args.work_dir)
    dev = work / "synth-fit.jsonl"
    code = synth_main(["--n", str(args.n), "--seed", str(args.seed), "--out", str(dev)])
    if code:
        return code
    return fit_main(
        [
            "--dev",
            str(dev),
            "--domain-dir",
            str(work / "domains"),
            "--seed",
            str(args.seed),
            "--steps",
            str(args.steps),
            "--out",
            args.out,
        ]
    )


def _train_adapter(args: argparse.Namespace, rest: list[str]) -> int:
    """Fine-tune the parser adapter (LoRA) on the generated corpus (not run by setup or CI)."""
    from dialogue.parsing.training.adapter import main as adapter_main

    return adapter_main(rest)


def _train_phrasing(args: argparse.Namespace, rest: list[str]) -> int:
    """Fine-tune the phrasing adapter (LoRA) on the generated questions (not run by setup or CI)."""
    from dialogue.phrasing.training.adapter import main as phrasing_main

    return phrasing_main(rest)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clarify", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("simulate", help="run the interaction loop with a simulated person")
    sim.add_argument("--domain", required=True, help="a shipped domain name or a JSON file")
    sim.add_argument(
        "--true",
        required=True,
        help="the person's tree: a tree name (explicit spaces), or a tree as JSON "
        "inline or in a file",
    )
    sim.add_argument(
        "--policy", default="eig", choices=["never", "always", "entropy", "eig", "random"]
    )
    sim.add_argument("--threshold", type=float, default=0.55)
    sim.add_argument("--cost", type=float, default=0.1, help="eig policy: ask above this gain")
    sim.add_argument("--beta", type=float, default=2.0)
    sim.add_argument("--alpha", type=float, default=0.8)
    sim.add_argument("--feature-likelihood", choices=["paper", "normalized"], default="normalized")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--out", default="trace.json")
    sim.set_defaults(run=_simulate)

    serve = sub.add_parser("serve", help="run the REST service and the web page")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument(
        "--database",
        default=None,
        help="SQLAlchemy URL (default: sqlite:///clarify.db in the working dir)",
    )
    serve.add_argument(
        "--domains",
        action="append",
        default=None,
        help="a domain file, or a folder of them, that requests may name (by file name "
        "without .json); repeatable",
    )
    serve.add_argument(
        "--no-model",
        action="store_true",
        help="grounding-only parsing and template questions (no language model)",
    )
    serve.add_argument(
        "--trusted-proxy",
        action="append",
        default=None,
        help="an address whose X-Forwarded-For is believed (repeatable; default: none)",
    )
    serve.add_argument(
        "--workers",
        type=int,
        default=None,
        help="server processes on this port, sharing one model process (default 1)",
    )
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(run=_serve)

    chat = sub.add_parser("chat", help="an interactive session in the terminal")
    chat.add_argument("--domain", default="dishwasher")
    chat.add_argument(
        "--policy", default="eig", choices=["never", "always", "entropy", "eig", "random"]
    )
    chat.add_argument("--cost", type=float, default=0.15)
    chat.add_argument("--database", default=None, help="keep the log in this SQLAlchemy URL")
    chat.add_argument("--no-model", action="store_true")
    chat.set_defaults(run=_chat)

    train = sub.add_parser("train-parser", help="refit the answer parser's calibration")
    train.add_argument("--n", type=int, default=300, help="templated dev answers to draw")
    train.add_argument("--seed", type=int, default=7)
    train.add_argument("--steps", type=int, default=2000)
    train.add_argument("--work-dir", default="runs/fit")
    train.add_argument("--out", default="dialogue/adapters/parse_calibration.json")
    train.set_defaults(run=_train_parser)

    key = sub.add_parser("hash-key", help="print the SHA-256 hash to configure an API key with")
    key.add_argument("key")
    key.set_defaults(run=_hash_key)

    ev = sub.add_parser(
        "eval", help="offline evaluations (clarify eval parse --help)", add_help=False
    )
    ev.add_argument("what", choices=["parse"])
    ev.set_defaults(run_rest=_eval)

    adapter = sub.add_parser(
        "train-adapter",
        help="fine-tune the parser's LoRA adapter (clarify train-adapter --help)",
        add_help=False,
    )
    adapter.set_defaults(run_rest=_train_adapter)

    phrasing = sub.add_parser(
        "train-phrasing",
        help="fine-tune the phrasing LoRA adapter (clarify train-phrasing --help)",
        add_help=False,
    )
    phrasing.set_defaults(run_rest=_train_phrasing)

    exp = sub.add_parser(
        "experiment", help="the paper's experiment grid (clarify experiment --help)", add_help=False
    )
    exp.set_defaults(run_rest=_experiment)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    from inference import InferenceError

    try:
        if hasattr(args, "run_rest"):
            result: Any = args.run_rest(args, rest)
        elif rest:
            parser.error(f"unrecognized arguments: {' '.join(rest)}")
        else:
            result = args.run(args)
    except (InferenceError, ValueError, OSError) as exc:
        print(f"clarify: error: {exc}", file=sys.stderr)
        return 2
    return int(result)


if __name__ == "__main__":
    raise SystemExit(main())
