"""flightlog.liblog: the libraries' log lines through the project's own sink, in words."""

import logging

from flightlog.liblog import describe, route_library_logs, unroute_library_logs


def test_an_sdo_abort_is_one_line_in_words_and_never_reaches_the_terminal(capsys):
    got = []
    h = route_library_logs(lambda level, line: got.append((level, line)))
    try:
        # what canopen.sdo.client logs when it gives up on a drive's answer
        logging.getLogger("canopen.sdo.client").error("Transfer aborted by client with code 0x%08X", 0x05040000)
        logging.getLogger("canopen.sdo.client").warning("No SDO response received")
        logging.getLogger("can.interfaces.udp").info("below the level: not passed on")
        logging.getLogger("somebody.else").warning("not a library we route")
    finally:
        unroute_library_logs(h)
    assert got == [(logging.ERROR, "canopen: an SDO transfer was aborted by this side: 0x05040000 (SDO protocol timed out)"),
                   (logging.WARNING, "canopen: no SDO answer in time; asking again")]
    err = capsys.readouterr().err
    assert "Transfer aborted" not in err and "No SDO response" not in err
    assert logging.getLogger("canopen").propagate      # handed back once unrouted


def test_an_abort_code_cia301_does_not_name_says_so():
    rec = logging.LogRecord("canopen.sdo.client", logging.ERROR, __file__, 1,
                            "Transfer aborted by server with code 0x%08X", (0x12345678,), None)
    assert describe(rec) == "canopen: an SDO transfer was aborted by the drive: 0x12345678 (an abort code CiA 301 does not name)"


def test_while_routed_nothing_reaches_the_root_logger_and_after_it_does_again(caplog):
    """The root logger is where Python's last resort (the terminal) and pytest's capture listen."""
    log = logging.getLogger("canopen.sdo.client")
    h = route_library_logs(lambda level, line: None)
    try:
        log.error("Transfer aborted by client with code 0x%08X", 0x05040000)
    finally:
        unroute_library_logs(h)
    assert not [r for r in caplog.records if r.name.startswith("canopen")]
    log.error("Transfer aborted by client with code 0x%08X", 0x05040000)
    assert [r.getMessage() for r in caplog.records] == ["Transfer aborted by client with code 0x05040000"]
