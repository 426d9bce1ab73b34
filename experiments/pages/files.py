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


def splice(doc_path, marker, fragment_path):
    """Replaces the part of `doc_path` between `<!-- begin MARKER -->` and `<!-- end MARKER -->`
    with the text of `fragment_path`, so that each script rewrites only its own part of a
    page several scripts write; a page without the markers gets them, with the part, at its
    end."""
    begin, end = f"<!-- begin {marker} -->", f"<!-- end {marker} -->"
    fragment = read_text(fragment_path)
    page = ""
    if os.path.exists(doc_path):
        with open(doc_path) as f:
            page = f.read()
    part = f"{begin}\n{fragment}\n{end}"
    if begin in page:
        head, rest = page.split(begin, 1)
        if end not in rest:
            raise SystemExit(f"{doc_path}: `{begin}` has no `{end}` after it")
        page = head + part + rest.split(end, 1)[1]
    else:
        page = (page.rstrip("\n") + "\n\n" if page.strip() else "") + part + "\n"
    with open(doc_path + ".part", "w") as f:
        f.write(page)
    os.replace(doc_path + ".part", doc_path)
