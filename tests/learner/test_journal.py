"""The journal: append-only JSON lines, fsynced records, a torn last line kept as a record."""

from __future__ import annotations

import json

import pytest

from learner.journal import Journal, JournalError, read_journal


def test_records_are_appended_in_order_and_survive_reopening(tmp_path):
    path = tmp_path / "journal.jsonl"
    with Journal(path) as journal:
        journal.write("start", config={"a": 1})
        journal.write("answer", answer="confirm")
    with Journal(path) as journal:
        assert [r["type"] for r in journal.records] == ["start", "answer"]
        journal.write("end")
    records, torn, _ = read_journal(path)
    assert [r["seq"] for r in records] == [0, 1, 2] and torn is None
    assert all(json.loads(line) for line in path.read_text().splitlines())


def test_a_torn_last_line_becomes_a_torn_record(tmp_path):
    path = tmp_path / "journal.jsonl"
    with Journal(path) as journal:
        journal.write("start")
    with path.open("a") as f:
        f.write('{"seq": 1, "type": "rollout_res')  # the kill came mid-write
    records, torn, _ = read_journal(path)
    assert len(records) == 1 and torn.startswith('{"seq": 1')
    with Journal(path) as journal:
        assert journal.records[-1]["type"] == "torn" and journal.records[-1]["seq"] == 1
    assert [json.loads(line)["type"] for line in path.read_text().splitlines()] == ["start", "torn"]


def test_a_corrupt_middle_line_is_refused_with_its_line(tmp_path):
    path = tmp_path / "journal.jsonl"
    path.write_text('{"seq": 0, "type": "start"}\nnot json\n{"seq": 1, "type": "end"}\n')
    with pytest.raises(JournalError, match=r"journal.jsonl:2: expected one JSON record per line"):
        read_journal(path)
    path.write_text('{"seq": 0, "type": "start"}\n{"seq": 5, "type": "end"}\n')
    with pytest.raises(JournalError, match=r":2: seq: expected 1, got 5"):
        read_journal(path)
