"""The check that a document's tables quote numbers their experiment's report contains."""

from benchmarks.doccheck import numbers, quoted_tables, unproduced

DOC = """# Title

## Equal steps

```bash
python -m benchmarks report grid-a
```

| env | row | HV mean (per seed) | ratio |
|---|---|---|---|
| mo-hopper-2d-v4 | EMOS | 99,023 (100,485; 97,759) | 1.37 [0.80, 5.46] |

Prose with 12,345 is not a table.

## Wall-clock

| env | HV |
|---|---|
| mo-hopper-2d-v4 | 88,253 |
"""


def test_numbers_are_read_as_written():
    assert numbers("99,023 (100,485; 3, 13) 1.37 [0.80, 5.46] 4.1.0 1M mo-hopper-2d-v4") == {
        "99,023", "100,485", "3", "13", "1.37", "0.80", "5.46"}


def test_a_number_the_report_does_not_contain_is_listed():
    report = "| EMOS | 99,023 ± 1,200 | ... 100,485 | 97,759 | ratio 1.37 | [0.80, 5.46] |"
    assert unproduced(DOC, {"grid-a": report}) == []
    # the 10-minute table truncated where the report rounds: 97,759 written as 97,758
    wrong = DOC.replace("97,759", "97,758")
    assert unproduced(wrong, {"grid-a": report}) == [(11, "97,758", "grid-a")]
    # a table under the next ## heading quotes no report; prose is not checked
    assert [row[1] for row in quoted_tables(DOC)] == [9, 11]
    assert unproduced(DOC, {}) == [(11, n, "grid-a") for n in sorted({"99,023", "100,485", "97,759", "1.37", "0.80",
                                                                      "5.46"})]


def test_an_ablation_command_quotes_its_ablation_page():
    doc = "## A\n\n```bash\npython -m benchmarks ablation abl-x\n```\n\n| configuration | HV |\n|---|---|\n| EMOS | 1.09 [0.89, 1.41] |\n"
    assert unproduced(doc, {"abl-x": "| EMOS | 1.09 [0.89, 1.41] not established |"}) == []
    assert unproduced(doc, {"abl-x": "| EMOS | 1.09 [0.89, 1.42] |"}) == [(9, "1.41", "abl-x")]
