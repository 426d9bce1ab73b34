"""The pages the experiments write: each module turns the files one experiment's script
leaves in its output folder (`neonav eval --json` summaries, episode CSVs, `metrics.jsonl`,
training seconds) into the Markdown page under docs/ that reports it.

The scripts call them through one entry point, `python3 -m pages SUBCOMMAND …` with
`experiments/` on PYTHONPATH; `python3 -m unittest discover -s experiments` tests them on
small fixture runs. Only the standard library is needed, except by `senv3-random`, which
reads AVD's MATLAB files with numpy and scipy.
"""
