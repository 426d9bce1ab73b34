"""`python3 -m pages SUBCOMMAND …`: one entry point for every page the experiments write.
Pages go to standard output; the scripts write them through a temporary file."""

import argparse

from . import avd, checkpoints, comparison, files, long_runs, one_home, results, scaling, senv3_random, sweep, transfer


def parser():
    p = argparse.ArgumentParser(prog="python3 -m pages", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND")

    c = sub.add_parser("results", help="docs/results.md from the runs of experiments/results.sh")
    c.add_argument("out", help="the folder of runs")
    c.add_argument("steps", type=int, help="training updates of every run")
    c.add_argument("tasks", type=int, help="test tasks every run was evaluated on")
    c.add_argument("commit")
    c.add_argument("cores", type=int)
    c.add_argument("plot", help="the collision curves' PNG, as the page links it")
    c.set_defaults(run=lambda a: results.page(a.out, a.steps, a.tasks, a.commit, a.cores, a.plot))

    c = sub.add_parser("comparison", help="the shipped recipe's comparison, from the runs of experiments/comparison.sh")
    c.add_argument("out", help="the folder of runs")
    c.add_argument("steps", type=int, help="training updates of every run")
    c.add_argument("tasks", type=int, help="test tasks every run was evaluated on")
    c.add_argument("commit")
    c.add_argument("cores", type=int)
    c.set_defaults(run=lambda a: comparison.page(a.out, a.steps, a.tasks, a.commit, a.cores))

    c = sub.add_parser("scaling", help="docs/benchmarks.md's scaling table, from the runs of experiments/scaling.sh")
    c.add_argument("out", help="the folder of runs")
    c.add_argument("target", type=float, help="the validation SR whose first crossing is timed")
    c.add_argument("val_tasks", type=int, help="validation tasks every checkpoint was scored on")
    c.add_argument("checkpoint_every", type=int, help="updates between the scored checkpoints")
    c.add_argument("commit")
    c.add_argument("cores", type=int)
    c.add_argument("workers", type=int, nargs="+", help="the worker counts run")
    c.set_defaults(run=lambda a: scaling.page(a.out, a.target, a.val_tasks, a.checkpoint_every, a.commit, a.cores, a.workers))

    c = sub.add_parser("splice", help="a page's part between <!-- begin MARKER --> and <!-- end MARKER --> replaced by a file")
    c.add_argument("doc", help="the page, rewritten in place")
    c.add_argument("marker")
    c.add_argument("fragment", help="the file with the new part")
    c.set_defaults(run=lambda a: files.splice(a.doc, a.marker, a.fragment))

    c = sub.add_parser("collision-curve", help="a summary with running_per_step, for `neonav collision-curves`")
    c.add_argument("summary", help="`neonav eval --json` output")
    c.add_argument("episodes", help="`neonav eval --csv` output, read when the summary predates running_per_step")
    c.add_argument("out", help="where to write the summary")
    c.set_defaults(run=lambda a: results.collision_curve(a.summary, a.episodes, a.out))

    c = sub.add_parser("one-home", help="docs/one-home.md from the runs of experiments/one-home.sh")
    c.add_argument("out")
    c.add_argument("steps", type=int)
    c.add_argument("tasks", type=int)
    c.add_argument("seed", type=int)
    c.add_argument("scene")
    c.add_argument("targets", type=int)
    c.add_argument("recipe", help="the training flags, as the page quotes them")
    c.add_argument("commit")
    c.add_argument("cores", type=int)
    c.add_argument("--preset", default="small", help="the runs' model preset")
    c.add_argument("--eval-tasks", type=int, default=100, help="tasks of the evaluations during training")
    c.set_defaults(run=lambda a: one_home.page(a.out, a.steps, a.tasks, a.seed, a.scene, a.targets,
                                               a.recipe, a.commit, a.cores, a.preset, a.eval_tasks))

    c = sub.add_parser("long-runs", help="docs/long-runs.md from the runs of experiments/long-runs.sh")
    c.add_argument("out")
    c.add_argument("steps", type=int)
    c.add_argument("tasks", type=int)
    c.add_argument("probe_tasks", type=int)
    c.add_argument("seed", type=int)
    c.add_argument("recipe")
    c.add_argument("commit")
    c.add_argument("cores", type=int)
    c.set_defaults(run=lambda a: long_runs.page(a.out, a.steps, a.tasks, a.probe_tasks, a.seed,
                                                a.recipe, a.commit, a.cores))

    c = sub.add_parser("transfer", help="docs/transfer.md from the run of experiments/transfer.sh")
    c.add_argument("metrics", help="the run's metrics.jsonl")
    c.add_argument("out", help="the folder with test.json, random.json, fresh.json, fresh-random.json")
    c.add_argument("model", help="the exported model")
    c.add_argument("commit")
    c.add_argument("seconds", help="the file with the run's training seconds")
    c.set_defaults(run=lambda a: transfer.page(a.metrics, a.out, a.model, a.commit, a.seconds))

    c = sub.add_parser("best-step", help="the step of the checkpoint with the best validation SR")
    c.add_argument("metrics", help="the run's metrics.jsonl")
    c.set_defaults(run=lambda a: print(transfer.best_step(a.metrics)))

    c = sub.add_parser("best-checkpoint", help="the checkpoint with the best validation SR among evaluation files")
    c.add_argument("prefix", help="the files are PREFIXstep-N.json (`neonav eval --json`)")
    c.set_defaults(run=lambda a: print(checkpoints.best_checkpoint(a.prefix)))

    c = sub.add_parser("actor-critic", help="docs/actor-critic.md from the runs of experiments/actor-critic.sh")
    c.add_argument("out")
    c.add_argument("commit")
    c.add_argument("steps", type=int)
    c.add_argument("workers", type=int)
    c.add_argument("arms", nargs="+")
    c.set_defaults(run=lambda a: checkpoints.actor_critic_page(a.out, a.commit, a.steps, a.workers, a.arms))

    c = sub.add_parser("encoder", help="docs/encoder.md from the runs of experiments/encoder.sh")
    c.add_argument("out")
    c.add_argument("commit")
    c.add_argument("steps", type=int)
    c.add_argument("encoder", help="the pre-trained CNN's folder (backbone.json)")
    c.add_argument("arms", nargs="+")
    c.set_defaults(run=lambda a: checkpoints.encoder_page(a.out, a.commit, a.steps, a.arms, a.encoder))

    c = sub.add_parser("navigator", help="docs/navigator.md from the run of experiments/navigator.sh")
    c.add_argument("out")
    c.add_argument("commit")
    c.add_argument("steps", type=int)
    c.add_argument("workers", type=int)
    c.add_argument("encoder", help="the pre-trained CNN's folder (backbone.json)")
    c.add_argument("--recipe", default="recipes/navigator.json", help="the recipe file the run trained")
    c.set_defaults(run=lambda a: checkpoints.navigator_page(a.out, a.commit, a.steps, a.workers, a.encoder, a.recipe))

    c = sub.add_parser("avd-random", help="OUT/random.md of experiments/avd.sh")
    c.add_argument("out")
    c.add_argument("commit")
    c.set_defaults(run=lambda a: avd.random_page(a.out, a.commit))

    c = sub.add_parser("sweep", help="the table of experiments/sweep.sh")
    c.add_argument("folder", help="the evaluations and probes of every checkpoint")
    c.add_argument("split")
    c.add_argument("tasks", type=int)
    c.add_argument("probe_tasks", type=int)
    c.add_argument("seed", type=int)
    c.set_defaults(run=lambda a: sweep.table(a.folder, a.split, a.tasks, a.probe_tasks, a.seed))

    c = sub.add_parser("senv3-random", help="the random baseline under a transcription of the paper's environment code")
    c.add_argument("avd_root", help="the folder with the paper's AVD homes")
    c.add_argument("lists", help="the paper's testdata/ folder")
    c.add_argument("--seed", type=int, default=0)
    c.set_defaults(run=lambda a: senv3_random.run(a.avd_root, a.lists, a.seed))
    return p


def main(argv=None):
    args = parser().parse_args(argv)
    try:
        args.run(args)
    except FileNotFoundError as e:
        raise SystemExit(f"{args.command}: {e.filename}: no such file") from None
    except KeyError as e:
        raise SystemExit(f"{args.command}: a summary lacks the field {e}") from None


if __name__ == "__main__":
    main()
