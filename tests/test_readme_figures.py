"""README.md's measured figures are what benchmarks/results/*.json render (benchmarks/render_readme.py)."""

import json
import re
import subprocess
import sys

from conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))
import render_readme  # noqa: E402


def test_readme_matches_the_results_files():
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "render_readme.py"), "--check"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_check_fails_on_a_hand_edited_figure(tmp_path):
    readme = (REPO / "docs" / "results.md").read_text()  # the measured results moved out of README.md
    m = re.search(r"(<!-- bench:baselines.summary:start -->\n)(.*?)(<!-- bench:baselines.summary:end -->)", readme, re.S)
    assert m, "docs/results.md has no baselines.summary block"
    edited = readme.replace(m.group(2), m.group(2).replace("|", "| 99.99 |", 1), 1)
    (tmp_path / "README.md").write_text(edited)
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "render_readme.py"), "--check", "--readme", str(tmp_path / "README.md")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "baselines.summary" in proc.stderr


def test_every_results_file_and_quoted_script_is_run_by_run_all():
    run_all = (REPO / "benchmarks" / "run_all.py").read_text()
    scripts = set(re.findall(r'"(bench_\w+\.py)"', run_all))
    docs = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    quoted = set(re.findall(r"bench_\w+\.py", "".join(p.read_text() for p in docs)))
    assert quoted <= scripts, f"README quotes benchmarks run_all.py does not run: {sorted(quoted - scripts)}"
    for path in (REPO / "benchmarks" / "results").glob("*.json"):
        doc = json.loads(path.read_text())
        # a results file is a run_all entry (a reduced run of a script may have a name of its own)
        assert re.search(rf'"{path.stem}": \("bench_\w+\.py"', run_all), f"{path.name}: not a run_all benchmark"
        assert {"source", "meta", "tables", "values"} <= set(doc) and {"date", "machine", "command", "cpu"} <= set(doc["meta"])
        assert render_readme.cpu_family(doc["meta"]["cpu"]) in ("Intel Xeon", "AMD EPYC"), path.name


def test_every_block_names_something_that_renders():
    readme = "".join(p.read_text() for p in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))])
    names = re.findall(r"<!-- bench:([\w.]+):start -->", readme)
    assert len(names) == len(re.findall(r"<!-- bench:[\w.]+:end -->", readme)) and len(names) >= 30
    cluster = (REPO / "docs" / "cluster.md").read_text()  # docs/*.md are rendered too
    assert {"dag.dag", "dag.meta", "dag.per_target"} <= set(re.findall(r"<!-- bench:([\w.]+):start -->", cluster))
    names += re.findall(r"<!-- bench:([\w.]+):start -->", cluster)
    results = render_readme.load()
    for name in names:
        assert render_readme.render_block(name, results).strip(), name


def test_a_benchmark_table_survives_the_results_file(tmp_path, monkeypatch):
    """write_report stores each named table cell for cell as its report shows it, and a --quick run writes
    outside benchmarks/results."""
    import reporting

    rows = [{"method": "fmap", "pairs": 6, "psnr": 25.2734}, {"method": "nn", "pairs": 6, "psnr": 20.6699}]
    table = reporting.Table("summary", rows, digits={"psnr": 2})
    shown = reporting.table([{"item": "cpu", "value": "x"}])  # shown, not stored
    reporting.write_report(tmp_path, "demo_test", ["## heading\n", table, shown], values={"x": 1.5}, quick=True)
    path = tmp_path / "results" / "demo_test.json"
    doc = json.loads(path.read_text())
    text = table.markdown()
    assert text.splitlines()[2] == "| fmap | 6 | 25.27 |"
    assert (tmp_path / "demo_test.md").read_text() == "## heading\n\n" + text + "\n" + shown
    assert list(doc["tables"]) == ["summary"] and render_readme.markdown(doc["tables"]["summary"]) + "\n" == text
    assert doc["values"] == {"x": 1.5} and doc["source"].startswith("measured by")
    monkeypatch.setenv("TRITEX_BENCH_RESULTS", str(tmp_path / "env"))
    assert reporting.write_results("demo_test", [table]).parent == tmp_path / "env"


def test_a_block_that_mixes_cpu_families_says_so():
    results = render_readme.load()
    assert render_readme.cpu_family("AMD EPYC 7B13 64-Core Processor") == "AMD EPYC"
    assert render_readme.cpus_note(results, ["quality", "quality_source_point"]) == ""  # both Intel Xeon
    results["quality_source_point"] = json.loads(json.dumps(results["quality_source_point"]))
    results["quality_source_point"]["meta"]["cpu"] = "AMD EPYC"
    body = render_readme.render_block("heads", results)
    assert body.endswith("*These figures come from different CPUs: AMD EPYC (`quality_source_point.json`); "
                         "Intel Xeon (`quality.json`).*")
    assert "different CPUs" not in render_readme.render_block("quality.pairs", results)
