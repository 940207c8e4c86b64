"""`python experiments/export_pretrained.py --agent NAME=RUN [--agent ...] --trained-by TEXT --eval-data DIR
[--heldout NAME=EVAL_JSON]`: write run folders' agents as shipped agents (mindjax/pretrained/weights/),
then evaluate each on --eval-data's test split (every question) beside the random walker and write
the figures into its manifest (mindjax.pretrained.export_pretrained, add_figures). --heldout quotes an
evaluation of the run on its own dataset's test split (`mindjax eval --run RUN` output)."""

import argparse
import json

from mindjax import enable_compilation_cache
from mindjax.pretrained import add_figures, export_pretrained


def pairs(items):
    out = {}
    for item in items or ():
        name, eq, value = item.partition("=")
        if not eq:
            raise SystemExit(f"expects NAME=VALUE, got {item!r}")
        out[name] = value
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--agent", action="append", required=True, metavar="NAME=RUN")
    p.add_argument("--trained-by", required=True, help="the commands that trained the runs, quoted in the manifest")
    p.add_argument("--eval-data", required=True, help="held-out dataset of the shipped figures (the tiny preset, seed 0)")
    p.add_argument("--heldout", action="append", metavar="NAME=EVAL_JSON", help="the run's own held-out evaluation")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    heldout = pairs(args.heldout)
    for name, run in pairs(args.agent).items():
        export_pretrained(run, name, trained_by=args.trained_by, overwrite=args.overwrite)
        quoted = None
        if name in heldout:
            with open(heldout[name]) as f:
                r = json.load(f)
            quoted = {"eval": heldout[name], "questions": len(r["questions"]), "spawn_heading": r["spawn_heading"],
                      "figures": {lvl: {k: row.get(k) for k in ("d_0", "d_T", "success", "spl", "accuracy", "n")}
                                  for lvl, row in r["aggregate"].items()}}
        m = add_figures(name, args.eval_data, heldout=quoted)
        print(json.dumps({"name": name, "models": m["models"], "agent_all": m["figures"]["agent"]["all"],
                          "random_all": m["figures"]["random_walker"]["all"]}, sort_keys=True), flush=True)


if __name__ == "__main__":
    enable_compilation_cache()
    main()
