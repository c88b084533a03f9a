"""Library errors name parameters; the CLI line names the options the user knows."""

from __future__ import annotations

from tumourmimic.cli.error_line import error_line, renamed_for_user
from tumourmimic.errors import TumourMimicError

OPTIONS = {"fault_texts": "--fault", "trials": "--trials",
           "allow_late_faults": "--allow-late-faults", "map_text": "--map"}


def test_the_source_and_the_quoted_parameters_become_options():
    err = TumourMimicError("t = 30 s is late; give more `trials`, or `allow_late_faults` "
                           "if you mean it", source="faults")
    line = error_line(renamed_for_user(err, {"fault_texts": "--fault"}, OPTIONS))
    assert line == ("tumourmimic: error: --fault: t = 30 s is late; give more --trials, or "
                    "--allow-late-faults if you mean it")


def test_a_source_the_user_did_not_type_stays_the_parameter():
    # an error about a value the user did not type must not name an option as its source;
    # the parameters it points to are still named as the command's options
    err = TumourMimicError("name it with `mapping` x_d1=VAR", source="mapping")
    out = renamed_for_user(err, {}, OPTIONS)
    assert str(out) == "mapping: name it with --map x_d1=VAR"


def test_a_quoted_name_without_an_option_and_a_file_source_are_kept():
    err = TumourMimicError("`not_an_option` is kept", source="rig.toml", line=4)
    out = renamed_for_user(err, {}, OPTIONS)
    assert out is err and str(out) == "rig.toml, line 4: `not_an_option` is kept"
