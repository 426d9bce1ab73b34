"""Every page on its fixture run against the page kept in tests/expected/ (written by the
same code when it lived in the scripts' heredocs, so that moving it changed no figure), and
the pieces that choose or compute something on cases made to catch them."""

import contextlib
import io
import json
import os
import tempfile
import unittest

from pages import __main__ as cli
from pages import checkpoints, results, senv3_random, transfer
from pages.tests import fixtures

EXPECTED = os.path.join(os.path.dirname(__file__), "expected")


def run_page(argv):
    """What `python3 -m pages ARGV` prints."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        cli.main(argv)
    return out.getvalue()


class Pages(unittest.TestCase):
    def test_every_page_matches_the_kept_one(self):
        for name, make in fixtures.PAGES.items():
            with self.subTest(page=name), tempfile.TemporaryDirectory() as folder:
                page = run_page([name] + make(folder)).replace(folder, "OUT")
                with open(os.path.join(EXPECTED, name + ".md")) as f:
                    self.assertEqual(page, f.read())

    def test_a_missing_run_file_is_named(self):
        with tempfile.TemporaryDirectory() as folder:
            args = fixtures.transfer_run(folder)
            os.remove(os.path.join(folder, "fresh.json"))
            with self.assertRaises(SystemExit) as stop:
                run_page(["transfer"] + args)
            self.assertIn("fresh.json: no such file", str(stop.exception))

    def test_a_corrupt_summary_is_named(self):
        with tempfile.TemporaryDirectory() as folder:
            args = fixtures.avd_random_runs(folder)
            fixtures.write_text(f"{folder}/random-paper-1.json", "{not json")
            with self.assertRaises(SystemExit) as stop:
                run_page(["avd-random"] + args)
            self.assertIn("random-paper-1.json: not JSON", str(stop.exception))

    def test_bad_arguments_stop_with_usage(self):
        with contextlib.redirect_stderr(io.StringIO()) as err, self.assertRaises(SystemExit) as stop:
            cli.main(["results", "OUT", "many", "1000", "c", "2", "plot.png"])
        self.assertEqual(stop.exception.code, 2)
        self.assertIn("invalid int value: 'many'", err.getvalue())


class Splice(unittest.TestCase):
    def test_only_the_marked_part_changes_and_a_page_without_it_gains_it(self):
        from pages import files
        with tempfile.TemporaryDirectory() as folder:
            doc, part = f"{folder}/page.md", f"{folder}/part.md"
            fixtures.write_text(doc, "intro\n<!-- begin a -->\nold a\n<!-- end a -->\n\ntail\n")
            fixtures.write_text(part, "new a\n")
            files.splice(doc, "a", part)
            with open(doc) as f:
                self.assertEqual(f.read(), "intro\n<!-- begin a -->\nnew a\n<!-- end a -->\n\ntail\n")
            fixtures.write_text(part, "b\n")
            files.splice(doc, "b", part)
            with open(doc) as f:
                self.assertTrue(f.read().endswith("tail\n\n<!-- begin b -->\nb\n<!-- end b -->\n"))
            fixtures.write_text(doc, "<!-- begin a -->\nno end\n")
            with self.assertRaises(SystemExit) as stop:
                files.splice(doc, "a", part)
            self.assertIn("has no `<!-- end a -->`", str(stop.exception))

    def test_a_summary_without_success_by_shortest_path_is_named(self):
        with tempfile.TemporaryDirectory() as folder:
            fixtures.write_json(f"{folder}/random.json", fixtures.summary(0.02, 0.01, 1.0, 10, policy="random"))
            with self.assertRaises(SystemExit) as stop:
                run_page(["comparison", folder, "10", "10", "c", "2"])
            self.assertIn("random: no success by shortest path", str(stop.exception))


class BestStep(unittest.TestCase):
    def test_best_success_then_spl_then_the_earlier_step(self):
        with tempfile.TemporaryDirectory() as folder:
            fixtures.transfer_run(folder)
            # 4000, 6000 and 8000 share the best SR; 6000 and 8000 the best SPL.
            self.assertEqual(transfer.best_step(f"{folder}/run/metrics.jsonl"), 6000)

    def test_no_evaluation_is_an_error(self):
        with tempfile.TemporaryDirectory() as folder:
            fixtures.write_metrics(f"{folder}/metrics.jsonl", {})
            with self.assertRaises(SystemExit) as stop:
                transfer.best_step(f"{folder}/metrics.jsonl")
            self.assertIn("no evaluation", str(stop.exception))


class BestCheckpoint(unittest.TestCase):
    def write(self, folder, step, success, spl):
        summary = {"success": success, "spl": spl, "collisions": 1.0, "episodes": 10,
                   "by_shortest_path": [{"actions": "1-4", "success": success}]}
        fixtures.write_json(f"{folder}/arm.val-step-{step:010d}.json", summary)

    def test_best_success_then_spl_then_the_earlier_step(self):
        with tempfile.TemporaryDirectory() as folder:
            # 2000 and 600 share the best SR and SPL (the earlier wins, by step, not by
            # name order); 4000 has the SR with a lower SPL.
            self.write(folder, 2000, 0.4, 0.2)
            self.write(folder, 600, 0.4, 0.2)
            self.write(folder, 4000, 0.4, 0.1)
            self.write(folder, 8000, 0.3, 0.3)
            self.assertEqual(checkpoints.best_checkpoint(f"{folder}/arm.val-"), "step-0000000600")

    def test_no_evaluation_is_an_error(self):
        with tempfile.TemporaryDirectory() as folder:
            with self.assertRaises(SystemExit) as stop:
                checkpoints.best_checkpoint(f"{folder}/arm.val-")
            self.assertIn("no evaluation", str(stop.exception))

    def test_a_row_gives_sr_by_shortest_path_with_absent_groups_as_zero(self):
        with tempfile.TemporaryDirectory() as folder:
            self.write(folder, 1, 0.25, 0.125)
            row = checkpoints.row("a", f"{folder}/arm.val-step-0000000001.json")
            self.assertEqual(row, "| a | 10 | 0.250 | 0.125 | 1.00 | 0.250 | 0.000 | 0.000 | 0.000 |")


class ActingSummary(unittest.TestCase):
    def write(self, folder, summary):
        path = os.path.join(folder, "test.json")
        with open(path, "w") as f:
            json.dump(summary, f)
        return path

    def test_the_settings_an_evaluation_acted_with_are_named(self):
        with tempfile.TemporaryDirectory() as folder:
            path = self.write(folder, {"stop_threshold": 0.85, "revisit_penalty": 1.0, "greedy": True})
            self.assertEqual(checkpoints.acting_summary(path),
                             "stop threshold 0.85, revisit penalty 1, greedy moves")
            path = self.write(folder, {"stop_threshold": 0.5, "revisit_penalty": 0.0, "greedy": False})
            self.assertEqual(checkpoints.acting_summary(path), "stop threshold 0.5, sampled moves")

    def test_an_evaluation_older_than_the_settings_or_missing_names_none(self):
        with tempfile.TemporaryDirectory() as folder:
            self.assertIsNone(checkpoints.acting_summary(self.write(folder, {"success": 0.5})))
            self.assertIsNone(checkpoints.acting_summary(os.path.join(folder, "absent.json")))


class CollisionCurve(unittest.TestCase):
    def curve(self, folder, summary, episodes=None):
        fixtures.write_json(f"{folder}/s.json", summary)
        if episodes is not None:
            fixtures.write_episodes(f"{folder}/s.csv", episodes)
        results.collision_curve(f"{folder}/s.json", f"{folder}/s.csv", f"{folder}/curve.json")
        with open(f"{folder}/curve.json") as f:
            return json.load(f)

    def test_running_episodes_come_from_the_episodes_when_the_summary_lacks_them(self):
        with tempfile.TemporaryDirectory() as folder:
            s = fixtures.summary(0.5, 0.2, 1.0, 3, collision_rate_per_step=[0.1, 0.2, 0.3, 0.0])
            curve = self.curve(folder, s, [(True, 1, 1), (False, 3, 2), (True, 2, 2)])
            self.assertEqual(curve["running_per_step"], [3, 2, 1, 0])
            self.assertEqual(curve["collision_rate_per_step"], [0.1, 0.2, 0.3, 0.0])

    def test_a_summary_that_has_them_is_kept(self):
        with tempfile.TemporaryDirectory() as folder:
            s = fixtures.summary(0.5, 0.2, 1.0, 3, collision_rate_per_step=[0.1], running_per_step=[7])
            self.assertEqual(self.curve(folder, s)["running_per_step"], [7])

    def test_an_old_summary_without_episodes_is_an_error(self):
        with tempfile.TemporaryDirectory() as folder:
            s = fixtures.summary(0.5, 0.2, 1.0, 3, collision_rate_per_step=[0.1])
            with self.assertRaises(SystemExit):
                self.curve(folder, s)


class Senv3Rules(unittest.TestCase):
    # Three views in a row along x, one metre apart, all facing +x; the middle one also
    # faces the other way after a rotation.
    POSES = {"a": (0.0, 0.0, 1.0, 0.0), "b": (1.0, 0.0, 1.0, 0.0), "c": (2.0, 0.0, 1.0, 0.0),
             "b_back": (1.0, 0.0, -1.0, 0.0)}

    def test_success_is_within_one_squared_metre_and_61_degrees(self):
        self.assertTrue(senv3_random.success(self.POSES, "b", "c"))
        self.assertFalse(senv3_random.success(self.POSES, "a", "c"))
        self.assertFalse(senv3_random.success(self.POSES, "b_back", "b"))

    def test_shortest_path_counts_nodes_both_ends_included(self):
        none = {a: "" for a in senv3_random.ACTIONS[:-1]}
        graph = {"a": {**none, "forward": "b"}, "b": {**none, "forward": "c"}, "c": dict(none)}
        self.assertEqual(senv3_random.path_nodes(graph, "a", "c"), 3)
        self.assertEqual(senv3_random.path_nodes(graph, "a", "a"), 1)
        with self.assertRaises(ValueError):
            senv3_random.path_nodes(graph, "c", "a")


if __name__ == "__main__":
    unittest.main()
