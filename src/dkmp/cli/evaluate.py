"""``dkmp evaluate``: a model's Table-I metrics on a split of a dataset, and its Fig.-4 plot."""

from __future__ import annotations

import argparse

from dkmp._io import Output, require_input
from dkmp.cli.args import (
    EXIT_OK,
    about,
    add_common,
    load_model,
    path_type,
    prepare,
    read_data,
)
from dkmp.errors import (
    InputError,
)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from dkmp._io import atomic_files, write_json
    from dkmp.experiments.plots import TableRow, markdown_table, plot_top_view
    from dkmp.model.metrics import evaluate_trajectories

    model = require_input("--model", args.model, "directory")
    data = require_input("--data", args.data)
    out_json = args.out_json or model / f"metrics-{args.split}.json"
    figure = args.figure or out_json.with_suffix(".png")
    outputs = [Output("--out-json", out_json), Output("--figure", figure)]
    prepare(args, {"--model": model, "--data": data}, outputs)
    policy = load_model("--model", model)
    ds = read_data("--data", data)
    with about("--data", data):
        demos = ds.subset(args.split)
        if not demos:
            raise InputError(f"holds no demonstrations in the split --split {args.split}")
        pred = policy.predict_trajectories(demos, policy.config.n_steps)
        metrics = evaluate_trajectories(pred, demos)
    scenario = demos[0].scenario
    row = TableRow(scenario, policy.training_summary.get("scenario", "?"), "DKMP", metrics)
    summary = {"model": str(model), "data": str(data), "split": args.split, **metrics.to_dict()}
    title = f"DKMP on {scenario} ({args.split}, n={len(demos)})"
    with atomic_files([out_json, figure], force=args.force) as (json_tmp, figure_tmp):
        write_json(json_tmp, summary, force=True)
        plot_top_view(demos, pred, figure_tmp, title, force=True)
    print(markdown_table([row]), end="")
    print(f"metrics → {out_json}, figure → {figure}")
    return EXIT_OK


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate a model on a dataset split",
        description="Table-I metrics, direction success and a Fig.-4 plot.",
    )
    p.add_argument("--model", type=path_type, required=True, help="model directory")
    p.add_argument("--data", type=path_type, required=True, help="dataset file")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument(
        "--out-json", type=path_type, help="metrics file (default MODEL/metrics-SPLIT.json)"
    )
    p.add_argument(
        "--figure", type=path_type, help="top-view PNG (default beside the metrics file)"
    )
    add_common(p, seed=False)
    p.set_defaults(func=cmd_evaluate)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``dkmp evaluate``."""
    _add_evaluate(sub)
