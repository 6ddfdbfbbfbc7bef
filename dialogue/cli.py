"""The `clarify` command. Heavy layers are imported inside each subcommand, so `simulate`
never loads torch and `serve` loads the model once, in the service's lifespan."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def _simulate(args: argparse.Namespace) -> int:
    import numpy as np

    import inference as inf
    from inference.simulate import true_tree

    domain = inf.load_domain(args.domain)
    if (
        isinstance(domain.hypotheses, inf.ExplicitSpace)
        and not args.true.lstrip().startswith("{")
        and not Path(args.true).is_file()
    ):
        person = true_tree(domain, args.true)
    else:
        text = (
            Path(args.true).read_text(encoding="utf-8") if Path(args.true).is_file() else args.true
        )
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as exc:
            raise inf.DomainError(
                "--true", f"line {exc.lineno} column {exc.colno}", f"invalid JSON: {exc.msg}"
            ) from exc
        person = inf.SimulatedPerson(inf.parse_tree(domain, raw, source="--true"))
    model = inf.UserModel(
        beta=args.beta, alpha=args.alpha, feature_likelihood=args.feature_likelihood
    )
    policy = inf.make_policy(args.policy, threshold=args.threshold, cost=args.cost)
    trace = inf.run_episode(
        domain, person, policy, np.random.default_rng(args.seed), user_model=model
    )
    Path(args.out).write_text(json.dumps(trace.to_json(), indent=2) + "\n", encoding="utf-8")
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
    import uvicorn

    from dialogue.service import create_app
    from dialogue.settings import Settings

    overrides: dict[str, Any] = {"host": args.host, "port": args.port}
    if args.database:
        overrides["database_url"] = args.database
    if args.domains:
        overrides["domains_dir"] = Path(args.domains)
    if args.no_model:
        overrides["load_model"] = False
    settings = Settings(**overrides)
    app = create_app(settings)
    print(f"Clarify on http://{settings.host}:{settings.port}/ (database {settings.database_url})",
          flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level)
    return 0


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
    serve.add_argument("--database", default=None,
                       help="SQLAlchemy URL (default: sqlite:///clarify.db in the working dir)")
    serve.add_argument("--domains", default=None, help="a folder of extra domain files")
    serve.add_argument("--no-model", action="store_true",
                       help="grounding-only parsing and template questions (no language model)")
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(run=_serve)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from inference import InferenceError

    try:
        result: Any = args.run(args)
    except (InferenceError, ValueError, OSError) as exc:
        print(f"clarify: error: {exc}", file=sys.stderr)
        return 2
    return int(result)


if __name__ == "__main__":
    raise SystemExit(main())
