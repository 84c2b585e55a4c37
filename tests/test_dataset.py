"""articap.toml and the dataset folder: entries, discovery by ARCTIC's naming, settings, one-line errors."""
import re
import shutil
import warnings

import pytest

from articap.pipelines.runner.dataset import DatasetError, load_dataset, parse_setting, subject_calibration


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    from articap.pipelines.demo.dataset import write_dataset

    folder = tmp_path_factory.mktemp("ds") / "ds"
    write_dataset(folder, seed=2, seconds=0.3, calib_seconds=0.5, rom_seconds=0.3, objects=("box",), takes=1,
                  truth_contact=False)
    return folder


TOML_HEAD = '[dataset]\nname = "lab2026"\n\n[settings]\ncontact_threshold_mm = 2.5\n\n'


def _write(ds, body: str):
    (ds / "articap.toml").write_text(TOML_HEAD + body)


def test_the_issues_example_keys_work_as_written(ds):
    _write(ds, '[objects.box]\ncalibration = "captures/s01/box_calib.c3d"\n\n'
               '[subjects.s01]\ncalibration = "captures/s01/rom_01.c3d"\n\n'
               '[[sequences]]\nsubject = "s01"\nname = "box_use_01"\nobject = "box"\n'
               'capture = "captures/s01/box_use_01.c3d"\n')
    d = load_dataset(ds)
    assert d.name == "lab2026" and d.settings["contact_threshold_mm"] == 2.5 and d.settings["outlier_mm"] == 3.0
    assert [s.key for s in d.sequences] == ["s01/box_use_01"]
    assert d.objects["box"].folder == ds / "objects" / "box"
    assert subject_calibration(d, "s01") == ds / "captures/s01/rom_01.c3d"
    assert d.out_dir(d.sequences[0]) == ds / "out" / "s01" / "box_use_01"


def test_captures_no_entry_names_are_found_by_arctics_naming_and_others_are_warned_about(ds):
    cap = ds / "captures" / "s01"
    shutil.copy(cap / "box_use_01.c3d", cap / "box_grab_02.c3d")
    shutil.copy(cap / "box_use_01.c3d", cap / "warmup.c3d")
    _write(ds, '[objects.box]\ncalibration = "captures/s01/box_calib.c3d"\n')   # no [[sequences]], no [subjects]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = load_dataset(ds)
    keys = [s.key for s in d.sequences]
    # rom_01 is no object's; box_calib is the box's calibration; warmup is not <object>_<action>_<nn>
    assert keys == ["s01/box_grab_02", "s01/box_use_01"]
    assert {s.object for s in d.sequences} == {"box"}
    assert any("warmup.c3d" in str(w.message) and "rom_01.c3d" in str(w.message) for w in caught)
    # the subject without a calibration entry is stage-I fitted on its first sequence
    assert subject_calibration(d, "s01") == cap / "box_grab_02.c3d"


def test_two_subjects_with_the_same_sequence_name_get_two_output_folders(ds):
    shutil.copytree(ds / "subjects" / "s01", ds / "subjects" / "s02")
    (ds / "captures" / "s02").mkdir()
    shutil.copy(ds / "captures/s01/box_use_01.c3d", ds / "captures/s02/box_use_01.c3d")
    _write(ds, '[objects.box]\ncalibration = "captures/s01/box_calib.c3d"\n')
    d = load_dataset(ds)
    outs = {d.out_dir(s) for s in d.sequences if s.name == "box_use_01"}
    assert outs == {ds / "out/s01/box_use_01", ds / "out/s02/box_use_01"}


def _entry(name="x_use_01", subject="s01", object="box", capture="captures/s01/box_use_01.c3d") -> str:
    return f'[[sequences]]\nsubject = "{subject}"\nname = "{name}"\nobject = "{object}"\ncapture = "{capture}"\n\n'


GOOD = _entry("box_use_01")


def _problem_free_load(ds):
    """load_dataset records the entries' problems and warns nothing about them (a run says them, or fails on them)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = load_dataset(ds)
    problems = [e.problem for e in (*d.sequences, *d.objects.values(), *d.subjects.values()) if e.problem]
    assert not [w for w in caught if any(p in str(w.message) for p in problems)]
    return d


def test_a_missing_capture_beside_a_good_one_is_that_entrys_problem(ds):
    _write(ds, _entry("box_use_02", capture="captures/s01/box_use_02.c3d") + GOOD)
    d = _problem_free_load(ds)
    bad, good = d.sequences
    assert (bad.key, good.key) == ("s01/box_use_02", "s01/box_use_01") and good.problem is None
    line = f"{ds / 'articap.toml'}: sequence s01/box_use_02: capture {ds / 'captures/s01/box_use_02.c3d'} does not exist"
    assert bad.problem == line
    assert d.sequence("s01/box_use_01") is good
    with pytest.raises(DatasetError) as e:   # running exactly that sequence fails on its line
        d.sequence("s01/box_use_02")
    assert str(e.value) == line
    with warnings.catch_warnings(record=True) as caught:   # running the other one: a warning, once
        warnings.simplefilter("always")
        assert d.warn_problems([good]) == [line]
        assert d.warn_problems([bad]) == []
    assert [str(w.message) for w in caught] == [line]
    # the subject without a calibration entry is stage-I fitted on its first sequence with a capture
    assert subject_calibration(d, "s01") == ds / "captures/s01/box_use_01.c3d"


def test_an_unknown_object_in_another_entry_is_that_entrys_problem(ds):
    _write(ds, _entry("mixer_use_01", object="mixer") + GOOD)
    d = _problem_free_load(ds)
    assert [(s.key, s.problem) for s in d.sequences] == [
        ("s01/mixer_use_01", f"{ds / 'articap.toml'}: sequence s01/mixer_use_01: object 'mixer' is neither an "
                             "[objects] table nor a folder objects/mixer with object.json"),
        ("s01/box_use_01", None)]
    assert d.warn_problems([d.sequence("s01/box_use_01")]) == [d.sequences[0].problem]


@pytest.mark.parametrize("body, key, names", [
    (_entry(object="mixer"), "s01/x_use_01", ["sequence s01/x_use_01", "object 'mixer'"]),
    (_entry(subject="s09"), "s09/x_use_01", ["sequence s09/x_use_01", "subject 's09'"]),
    (_entry(capture="captures/s01/nope.c3d"), "s01/x_use_01", ["sequence s01/x_use_01", "nope.c3d does not exist"]),
    ('[[sequences]]\nsubject = "s01"\nname = "x_use_01"\n', "s01/x_use_01", ["#2", "lacks object, capture"]),
    ('[[sequences]]\nobject = "box"\ncapture = "captures/s01/box_use_01.c3d"\n', "[[sequences]] #2",
     ["#2", "lacks name"]),
    (GOOD, "s01/box_use_01", ["s01/box_use_01", "#1 and #2", "give each its own name"]),
])
def test_a_bad_sequence_entry_is_a_one_line_problem_naming_it_and_the_good_one_runs(ds, body, key, names):
    _write(ds, GOOD + body)
    d = _problem_free_load(ds)
    entry = {s.key: s for s in d.sequences}[key]
    msg = entry.problem
    assert msg and "\n" not in msg and str(ds / "articap.toml") in msg
    for n in names:
        assert n in msg
    if key != "s01/box_use_01":
        assert d.sequence("s01/box_use_01").problem is None
    with pytest.raises(DatasetError, match=re.escape(msg)):
        d.sequence(key)


@pytest.mark.parametrize("body, kind, name, names", [
    ('[objects.mixer]\ncalibration = "captures/s01/m.c3d"\n', "objects", "mixer",
     ["[objects.mixer]", "object.json does not exist"]),
    ('[objects.box]\ncalibration = "captures/s01/nope.c3d"\n', "objects", "box",
     ["[objects.box] calibration", "nope.c3d does not exist"]),
    ('[subjects.s01]\ncalibration = "captures/s01/nope.c3d"\n', "subjects", "s01",
     ["[subjects.s01] calibration", "nope.c3d does not exist"]),
    ('[objects]\nbox = 3\n', "objects", "box", ["[objects.box] must be a table"]),
])
def test_a_bad_object_or_subject_fails_only_the_sequences_that_need_it(ds, body, kind, name, names):
    from articap.pipelines.runner.batch import prepare

    _write(ds, body + GOOD)
    d = _problem_free_load(ds)
    msg = getattr(d, kind)[name].problem
    assert msg and "\n" not in msg and str(ds / "articap.toml") in msg
    for n in names:
        assert n in msg
    entry = d.sequence("s01/box_use_01")
    assert entry.problem is None
    needed = name in (entry.object, entry.subject)
    assert d.warn_problems([entry]) == ([] if needed else [msg])
    if needed:   # the run that needs it fails on it at once (nothing calibrated or fitted)
        rows, blocked = prepare(d, [entry], echo=lambda s: None)
        assert [(r["status"], r["reason"]) for r in rows if r.get(kind[:-1]) == name] == [("failed", msg)]
        assert list(blocked) == [entry.key]


@pytest.mark.parametrize("body", [
    '[settings.x]\n',
    '[[sequences]\n',
    'dataset = 3\n',
    'sequences = 3\n',
    '[settings]\ncontact_threshold_mm = "three"\n',
])
def test_a_bad_file_is_still_a_one_line_error(ds, body):
    (ds / "articap.toml").write_text(body)
    with pytest.raises(DatasetError) as e:
        load_dataset(ds)
    msg = str(e.value)
    assert "\n" not in msg and str(ds / "articap.toml") in msg


@pytest.mark.parametrize("body, names", [
    ('[setings]\ncontact_threshold_mm = 2\n', ["[setings]", "unknown table", "did you mean [settings]?"]),
    ('[dataset.extra]\nx = 1\n', ["[dataset] extra", "unknown key", "known: name, seed, simulated"]),
    ('[dataset]\nnmae = "x"\n', ["[dataset] nmae", "unknown key", "did you mean name?"]),
    ('[objects.box]\ncalibraton = "captures/s01/box_calib.c3d"\n',
     ["[objects.box] calibraton", "unknown key", "did you mean calibration?"]),
    ('[subjects.s01]\nfoldr = "subjects/s01"\n', ["[subjects.s01] foldr", "did you mean folder?"]),
    (GOOD.replace("capture =", "captur ="), ["[[sequences]] #1 captur", "did you mean capture?"]),
    ('[settings]\ncontact_treshold_mm = 2\n',
     ["[settings] contact_treshold_mm", "unknown setting", "did you mean contact_threshold_mm?"]),
    ('object = "box"\n', ["object", "unknown key", "did you mean [objects]?"]),
])
def test_a_typo_anywhere_is_a_one_line_error_with_the_closest_known_name(ds, body, names):
    (ds / "articap.toml").write_text(body)
    with pytest.raises(DatasetError) as e:
        load_dataset(ds)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{ds / 'articap.toml'}: ")
    for n in names:
        assert n in msg, msg


def test_settings_are_typed_and_checked_on_the_command_line_and_in_the_file(ds):
    assert parse_setting("contact_threshold_mm=2") == ("contact_threshold_mm", 2.0)
    assert parse_setting("export_glb=yes") == ("export_glb", True)
    assert parse_setting("hand_smooth=3") == ("hand_smooth", 3)
    for bad in ("nope=1", "contact_threshold_mm", "hand_smooth=1.5", "outlier_mm=-1", "export_glb=maybe"):
        with pytest.raises(DatasetError, match="--set"):
            parse_setting(bad)
    (ds / "articap.toml").write_text('[settings]\ncontact_threshold_mm = "three"\n')
    with pytest.raises(DatasetError, match="contact_threshold_mm must be float"):
        load_dataset(ds)
    (ds / "articap.toml").write_text('[settings]\nthreshold = 3\n')
    with pytest.raises(DatasetError, match="unknown setting"):
        load_dataset(ds)


def test_a_folder_without_articap_toml_says_so(tmp_path):
    with pytest.raises(DatasetError, match="no articap.toml"):
        load_dataset(tmp_path)
    with pytest.raises(DatasetError, match="no such dataset folder"):
        load_dataset(tmp_path / "missing")


def test_select_and_lookup_say_what_exists(source):
    d = load_dataset(source)
    assert [s.key for s in d.select("s01/*")] == ["s01/box_use_01"]
    with pytest.raises(DatasetError, match="no sequence matches"):
        d.select("s02/*")
    with pytest.raises(DatasetError, match="the dataset has s01/box_use_01"):
        d.sequence("s01/laptop_use_01")
