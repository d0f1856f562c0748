"""The mutation benchmark's recheck: what it copies and which mutants it retests."""

import benchmarks.mutation as mutation


def test_a_recheck_copies_changed_sources_and_names_only_the_mutated_ones(tmp_path, monkeypatch):
    root, work = tmp_path / "checkout", tmp_path / "work"
    files = {"sb3_wp/envs/__init__.py": "a = 1\n", "sb3_wp/envs/task.py": "b = 2\n", "sb3_wp/snr.py": "c = 3\n"}
    for relative, text in files.items():
        for base in (root, work):
            (base / relative).parent.mkdir(parents=True, exist_ok=True)
            (base / relative).write_text(text)
    monkeypatch.setattr(mutation, "ROOT", root)
    assert mutation.copy_changed_sources(work, ["sb3_wp/envs/*"]) == []
    (root / "sb3_wp/envs/__init__.py").write_text("a = 10\n")
    (root / "sb3_wp/snr.py").write_text("c = 30\n")
    (root / "sb3_wp/envs/new.py").write_text("d = 4\n")
    changed = mutation.copy_changed_sources(work, ["sb3_wp/envs/*"])
    # The package's own module name for __init__; snr.py is copied (the tests run on it) but not mutated here.
    assert changed == ["sb3_wp.envs", "sb3_wp.envs.new"]
    for relative in ("sb3_wp/envs/__init__.py", "sb3_wp/snr.py", "sb3_wp/envs/new.py", "sb3_wp/envs/task.py"):
        assert (work / relative).read_text() == (root / relative).read_text()
