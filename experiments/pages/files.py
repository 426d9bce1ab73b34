"""Reading the files a run leaves, with errors that name the file."""

import json
import os


def load_json(path):
    """The JSON document at `path`."""
    with open(path) as f:
        try:
            return json.load(f)
        except json.JSONDecodeError as e:
            raise SystemExit(f"{path}: not JSON ({e})") from None


def load_json_if_present(path):
    """The JSON document at `path`, or None where there is no such file."""
    return load_json(path) if os.path.exists(path) else None


def read_text(path):
    """The file's text without surrounding whitespace."""
    with open(path) as f:
        return f.read().strip()


def read_text_if_present(path):
    """The file's text without surrounding whitespace, or None where there is no such file."""
    return read_text(path) if os.path.exists(path) else None


def metrics_lines(path):
    """Every record of a `metrics.jsonl`, in order."""
    with open(path) as f:
        records = []
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise SystemExit(f"{path}:{number}: not JSON ({e})") from None
        return records


def evaluations(path):
    """[(step, evaluation)] of the records of a `metrics.jsonl` that carry an evaluation."""
    return [(m["step"], m["eval"]) for m in metrics_lines(path) if m.get("eval")]
