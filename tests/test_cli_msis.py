

def test_object_db_out_of_any_scale_is_one_line(tmp_path, capsys):
    from clihelp import one_line_error, run as run_cli

    for v in ("1e308", "-1e308", "1001"):
        code, _, err = run_cli(["msis", "live", "-", "--out", str(tmp_path / "o"), "--object-db", v], capsys)
        assert one_line_error(code, err) and "--object-db must be within -1000..1000 dB" in err, err
    assert not (tmp_path / "o").exists()
