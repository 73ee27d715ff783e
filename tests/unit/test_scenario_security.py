"""Scenario files and text equations are data: nothing in them runs (issue 9, item 3).

Every hostile input here is refused with a ScenarioError/ModelError (ValueErrors) that names the
cause, and a sentinel file proves that the payload did not run.
"""

import sys
import textwrap
import tracemalloc

import numpy as np
import pytest
import sympy as sp

from hierflat import ControlAffineSystem
from hierflat._safe_expr import MAX_DEPTH, MAX_LENGTH, ExpressionError, parse_expression
from hierflat.controllers import check_gain_order, gain_poles, gains_from_poles
from hierflat.errors import ModelError
from hierflat.models import register_model
from hierflat.scenario import MAX_FILE_BYTES, ScenarioError, load_scenarios, run_file


# =========================================================================== the expression parser
@pytest.fixture
def syms():
    p, v, theta, g, u, m = sp.symbols("p v theta g u m")
    return {"p": p, "v": v, "theta": theta, "g": g, "u": u, "m": m}


@pytest.mark.parametrize(
    "text",
    ["v*cos(theta)", "3/p**2", "-g + u/m", "1/2*p", "atan2(p, v) + sqrt(Abs(p))", "exp(-p)*sinh(v)/tanh(m)",
     "log(p, 2) + sign(v)", "p**-2 - p**(1/2)", "2*pi*E**p", "p - (v - p)/m/2", "+p - -v"],
)  # fmt: skip
def test_parser_gives_the_expression_sympy_would(text, syms):
    # these texts are known to be harmless, so sympify may read them for the comparison
    expected = sp.sympify(text, locals=syms)
    assert parse_expression(text, syms) == expected
    # and the two agree numerically as well (same symbols, not look-alikes)
    vals = {syms[k]: 0.3 + 0.1 * i for i, k in enumerate(syms)}
    assert complex(parse_expression(text, syms).evalf(subs=vals)) == pytest.approx(complex(expected.evalf(subs=vals)))


def test_parser_uses_the_callers_symbols_with_their_assumptions():
    th = sp.Symbol("theta", real=True)
    e = parse_expression("cos(theta)**2 + sin(theta)**2", {"theta": th})
    assert e.free_symbols == {th} and sp.simplify(e) == 1
    E = sp.Symbol("E", positive=True)  # a user symbol named like a constant wins
    assert parse_expression("2*E", {"E": E}) == 2 * E


@pytest.mark.parametrize(
    ("text", "token"),
    [
        ("__import__('os').system('touch {s}')", "__import__('os').system"),
        ("().__class__.__bases__[0].__subclasses__()", "__subclasses__"),
        ("p.__class__", "p.__class__"),
        ("p[0]", "p[0]"),
        ("(lambda: 1)()", "lambda"),
        ("[x for x in ()]", "a comprehension"),
        ("'touch {s}'", "'touch"),
        ("open('{s}', 'w')", "open"),
        ("exec('print(1)')", "exec"),
        ("eval('1')", "eval"),
        ("sin(p, v)", "sin takes 1"),
        ("sin(x=p)", "keyword"),
        ("p if v else m", "if ... else"),
        ("p ^ 2", "^"),
        ("p // 2", "//"),
        ("p @ v", "@"),
        ("q + p", "q"),
        ("__builtins__", "__builtins__"),
        ("sin", "without arguments"),
        ("1j * p", "complex"),
        ("1e999 * p", "finite"),
        ("p +", "not a valid expression"),
        ("", "empty"),
        ("p == v", "comparison"),
        ("(p := 2)", "':='"),
    ],
)
def test_parser_refuses_everything_but_arithmetic(text, token, syms, tmp_path):
    sentinel = tmp_path / "sentinel"
    with pytest.raises(ExpressionError) as info:
        parse_expression(text.format(s=sentinel), syms, what="f[1]")
    msg = str(info.value)
    assert token in msg and msg.startswith("f[1]"), msg
    assert isinstance(info.value, ModelError) and isinstance(info.value, ValueError)
    assert not sentinel.exists()


def test_unknown_names_are_listed_with_the_allowed_ones(syms):
    with pytest.raises(
        ExpressionError, match=r"unknown name \(at 'q'\).*symbols: g, m, p, theta, u, v.*functions: sin"
    ):
        parse_expression("q*p", syms)
    q = parse_expression("q*p", syms, create_symbols=True).free_symbols - {syms["p"]}
    assert [s.name for s in q] == ["q"]
    with pytest.raises(ExpressionError, match="unknown name"):  # never a dunder, even when creating symbols
        parse_expression("__class__", syms, create_symbols=True)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("10**10**10", "exact power is too large"),
        ("9**9**9", "exact power is too large"),
        ("(2*p)**100**100", "exact power is too large"),
        ("((2*p)**100)**100", "exact power is too large"),
        ("1.5**1e10", "not a finite real number"),
        ("(" * (MAX_DEPTH + 1) + "p" + ")" * (MAX_DEPTH + 1), f"deeper than {MAX_DEPTH}"),
        ("-" * 5000 + "p", "cannot be parsed|deeper than"),
        ("sin(" * (MAX_DEPTH + 2) + "p" + ")" * (MAX_DEPTH + 2), f"deeper than {MAX_DEPTH}"),
        ("p" + "+p" * (MAX_LENGTH // 2), f"more than the {MAX_LENGTH}"),
    ],
)
def test_hostile_sizes_are_bounded(text, match, syms):
    with pytest.raises(ExpressionError, match=match):
        parse_expression(text, syms)


def test_long_flat_sums_are_not_nesting(syms):
    """A + b + c ... is one level however long: an 800-term sum parses."""
    text = "+".join(f"{k}*p**{k}" for k in range(1, 801))
    e = parse_expression(text, syms)
    assert len(e.args) == 800 and e.subs(syms["p"], 1) == sum(range(1, 801))


# =========================================================================== ControlAffineSystem from text
def test_text_equations_are_parsed_not_evaluated(tmp_path):
    p, v, u = sp.symbols("p v u")
    sentinel = tmp_path / "sentinel"
    payload = f"__import__('os').system('touch {sentinel}')"
    for kw in (
        {"f": [payload, "0"], "g": [0, 1]},
        {"f": ["v", "0"], "g": [[payload], [1]]},
        {"f": ["v", "0"], "g": [0, 1], "outputs": [payload]},
        {"f": [{"a": 1}, "0"], "g": [0, 1]},  # not a scalar: refused, not str()-ed and eval-ed
    ):
        kw.setdefault("outputs", [p])
        with pytest.raises(ModelError):
            ControlAffineSystem(states=[p, v], inputs=[u], **kw)
    with pytest.raises(ModelError, match=r"rhs\[1\].*__import__"):
        ControlAffineSystem.from_equations([p, v], [u], ["v", payload], [p])
    assert not sentinel.exists()


def test_objects_are_never_converted_through_their_text(tmp_path):
    """sympify(obj) falls back to eval(str(obj)) for unknown objects; strict conversion does not."""
    sentinel = tmp_path / "sentinel"

    class Sneaky:
        def __str__(self):
            return f"__import__('os').system('touch {sentinel}')"

        __repr__ = __str__

    p, v, u = sp.symbols("p v u")
    with pytest.raises(ModelError, match="not a sympy expression"):
        ControlAffineSystem(states=[p, v], inputs=[u], f=[Sneaky(), 0], g=[0, 1], outputs=[p])
    with pytest.raises(ModelError):
        ControlAffineSystem(states=[p, v], inputs=[u], f=[v, 0], g=[[Sneaky()], [1]], outputs=[p])
    assert not sentinel.exists()


def test_legitimate_text_models_work():
    p, v, u = sp.symbols("p v u")
    maglev = ControlAffineSystem(states=[p, v], inputs=[u], f=["v", "3/p**2"], g=[0, 1], outputs=[p])
    assert list(maglev.f) == [v, 3 / p**2]
    th = sp.Symbol("theta", real=True)
    uni = ControlAffineSystem(
        states=["x", "y", th], inputs=["v", "w"], f=[0, 0, 0],
        g=[["cos(theta)", 0], ["sin(theta)", 0], [0, 1]], outputs=["x", "y"],
    )  # fmt: skip
    assert uni.g[0, 0] == sp.cos(th)  # the declared (real) theta, not a look-alike
    np.testing.assert_allclose(uni.dynamics([0, 0, 0.5], [2.0, 0.0]), [2 * np.cos(0.5), 2 * np.sin(0.5), 0.0])
    fall = ControlAffineSystem.from_equations(["x", "vx"], ["u"], ["vx", "-g + u/m"], ["x"], params={"g": 9.81, "m": 2})
    np.testing.assert_allclose(fall.dynamics([0.0, 1.0], [4.0]), [1.0, -9.81 + 2.0])
    g_ = sp.Symbol("g", positive=True)  # a parameter symbol used both in sympy and in text is one symbol
    mixed = ControlAffineSystem(states=[p, v], inputs=[u], f=[v, "-g*p"], g=[0, g_], outputs=[p], params={g_: 2.0})
    assert mixed.f[1] == -g_ * p and mixed.params[g_] == 2.0


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"name": "maglev\nimport os"}, r"name 'maglev\\nimport os' contains the control character U\+000A"),
        ({"name": "x\rprint(1)"}, r"U\+000D"),
        ({"name": "x\u2028y"}, r"U\+2028"),
        ({"name": 'x"""; __import__("os").system("true") #'}, "contains '\"'"),
        ({"name": "x\\N"}, "backslash"),
        ({"name": "x" * 2000}, "characters long"),
        ({"states": ["p\n", "v"]}, r"states\[0\].*control character"),
        ({"inputs": [sp.Symbol("u\x00")]}, r"inputs\[0\].*U\+0000"),
        ({"output_names": ["pos\nx"]}, r"output_names\[0\]"),
        ({"params": {"k\tz": 1.0}}, "params key"),
    ],
)
def test_names_written_into_code_are_validated(kw, match):
    base = {"states": ["p", "v"], "inputs": ["u"], "f": ["v", "0"], "g": [0, 1], "outputs": ["p"]}
    base.update(kw)
    with pytest.raises(ModelError, match=match):
        ControlAffineSystem(**base)


def test_ordinary_names_are_kept():
    s = ControlAffineSystem(["p", "v"], ["u"], ["v", "0"], [0, 1], ["p"], name="Spong's robot (ε = 0.1), v2")
    assert s.name == "Spong's robot (ε = 0.1), v2"
    assert s.dynamics([0.0, 1.0], [2.0]).tolist() == [1.0, 2.0]


# =========================================================================== scenario models
SCENARIO = """
scenarios:
  s:
    model: {model}
    model_params: {params}
    architecture: two-level
    decay: 1
    x0: [0, 0]
    t_span: [0, 1]
    plan: {{kind: straight_line, z0: [0], zf: [1]}}
"""


def _write(tmp_path, text, name="s.yaml"):
    f = tmp_path / name
    f.write_text(text, encoding="utf-8")
    return f


@pytest.mark.parametrize("allow", [False, True])
def test_os_system_in_a_scenario_never_runs(tmp_path, allow):
    sentinel = tmp_path / "sentinel"
    f = _write(tmp_path, SCENARIO.format(model='"os:system"', params=f'{{command: "touch {sentinel}"}}'))
    with pytest.raises(ScenarioError) as info:
        load_scenarios(f, allow_import=allow)
    msg = str(info.value)
    assert msg.startswith("scenarios.s.model:") and "s.yaml, line 4" in msg
    if allow:
        assert "standard library" in msg
    else:
        assert "refused by default" in msg and "register_model" in msg and "--allow-import" in msg
    with pytest.raises(ScenarioError):
        run_file(f, tmp_path / "out", stream=None, keep_going=True, allow_import=allow)
    assert not sentinel.exists()


@pytest.mark.parametrize(
    ("ref", "match"),
    [
        ("builtins:exec", "standard library or its builtins"),
        ("subprocess:run", "standard library"),
        ("shutil:rmtree", "standard library"),
        ("antigravity:geohash", "standard library"),
        ("os.path:join", "standard library"),
        ("hierflat.sweeps:sweep", "only hierflat.models"),
        ("hierflat.scenario:run_file", "only hierflat.models"),
        ("hierflat.models.catalog:_describe", "private"),
        ("my_pkg._internal:f", "private"),
    ],
)
def test_opt_in_still_refuses_stdlib_builtins_and_internals_before_importing(tmp_path, ref, match):
    mod = ref.split(":")[0]
    was_loaded = mod in sys.modules
    f = _write(tmp_path, SCENARIO.format(model=f'"{ref}"', params="{}"))
    with pytest.raises(ScenarioError, match=match):
        load_scenarios(f, allow_import=True)
    assert (mod in sys.modules) == was_loaded  # nothing was imported


@pytest.mark.parametrize(
    ("ref", "params"),
    [
        ("sympy:sympify", "{{a: \"__import__('os').system('touch {sentinel}')\"}}"),
        ("sympy.parsing.sympy_parser:parse_expr", "{{s: \"__import__('os').system('touch {sentinel}')\"}}"),
        ("yaml:unsafe_load", "{{stream: \"!!python/object/apply:os.system ['touch {sentinel}']\"}}"),
        ("pandas:read_pickle", "{{filepath_or_buffer: '{sentinel}.pkl'}}"),
        ("numpy:load", "{{file: '{sentinel}.npy', allow_pickle: true}}"),
    ],
)
def test_opt_in_refuses_libraries_that_evaluate_text_or_unpickle(tmp_path, ref, params):
    """--allow-import means "functions of my own package", not sympify or yaml.unsafe_load."""
    sentinel = tmp_path / "sentinel"
    f = _write(tmp_path, SCENARIO.format(model=f'"{ref}"', params=params.format(sentinel=sentinel)))
    with pytest.raises(ScenarioError, match="is a library, not a model package"):
        load_scenarios(f, allow_import=True)
    with pytest.raises(ScenarioError):
        run_file(f, tmp_path / "out", stream=None, keep_going=True, allow_import=True)
    assert not sentinel.exists()


def test_opt_in_refuses_a_library_function_re_exported_by_a_user_module(tmp_path, monkeypatch):
    pkg = tmp_path / "reexport_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from sympy import sympify as build\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    sentinel = tmp_path / "sentinel"
    f = _write(
        tmp_path,
        SCENARIO.format(model='"reexport_pkg:build"', params=f"{{a: \"__import__('os').system('touch {sentinel}')\"}}"),
    )
    with pytest.raises(ScenarioError, match="a function of the library 'sympy'"):
        load_scenarios(f, allow_import=True)
    assert not sentinel.exists()


def test_a_file_cannot_opt_itself_in(tmp_path):
    f = _write(
        tmp_path,
        SCENARIO.format(model='"os:system"', params="{}").replace("    decay", "    allow_import: true\n    decay"),
    )
    with pytest.raises(ScenarioError, match=r"allow_import: unknown field"):
        load_scenarios(f)


def test_registered_and_shipped_names_need_no_opt_in(tmp_path):
    def line(mass: float = 1.0):
        x, v, u = sp.symbols("x v u")
        return ControlAffineSystem([x, v], [u], [v, 0], [0, 1 / mass], [x], name="line")

    register_model("test.security.line", line, replace=True)
    f = _write(tmp_path, SCENARIO.format(model="test.security.line", params="{mass: 2.0}"))
    sc = load_scenarios(f)["s"]
    assert not sc.allow_import and float(sc.build().plant.g[1, 0]) == 0.5  # model_params reached the function
    with pytest.raises(ScenarioError, match=r"unknown model 'test.security.lin'; did you mean 'test.security.line'"):
        load_scenarios(_write(tmp_path, SCENARIO.format(model="test.security.lin", params="{}")))


def test_yaml_python_tags_do_not_construct_objects(tmp_path):
    sentinel = tmp_path / "sentinel"
    f = _write(tmp_path, f'scenarios: !!python/object/apply:os.system ["touch {sentinel}"]\n')
    with pytest.raises(ScenarioError, match=r"s\.yaml, line 1: the YAML tag .*python/object/apply:os\.system"):
        load_scenarios(f)
    f = _write(tmp_path, f'scenarios: {{s: !!python/object/apply:os.system ["touch {sentinel}"]}}\n')
    with pytest.raises(ScenarioError, match="YAML tag"):
        load_scenarios(f)
    f = _write(tmp_path, 'scenarios: {s: {model: !!python/name:os.system ""}}\n')
    with pytest.raises(ScenarioError, match="not valid YAML.*python/name"):
        load_scenarios(f)
    assert not sentinel.exists()


# =========================================================================== YAML bounds
BILLION_LAUGHS = textwrap.dedent(
    """\
    a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
    b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
    c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
    d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
    e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
    f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
    g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
    h: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
    i: &i [*h,*h,*h,*h,*h,*h,*h,*h,*h]
    scenarios: *i
    """
)


def test_alias_bomb_is_refused_before_it_expands(tmp_path):
    f = _write(tmp_path, BILLION_LAUGHS)
    assert len(BILLION_LAUGHS.encode()) < 400
    tracemalloc.start()
    try:
        with pytest.raises(ScenarioError, match=r"s\.yaml, line 1: YAML anchors and aliases \(&a\) are not accepted"):
            load_scenarios(f)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 5_000_000  # expanded, the 9**9 strings would take gigabytes


def test_a_single_alias_is_refused_too(tmp_path):
    text = SCENARIO.format(model="pvtol", params="{}").replace("decay: 1", "decay: &d 1\n    region: *d")
    with pytest.raises(ScenarioError, match="anchors and aliases"):
        load_scenarios(_write(tmp_path, text))


@pytest.mark.parametrize(
    ("content", "match"),
    [
        pytest.param(b"[" * 100_000 + b"]" * 100_000, "nested more than 32 levels", id="deep-flow"),
        pytest.param(
            b"a:\n" + b"".join(b" " * (2 * i + 2) + b"a:\n" for i in range(200)), "nested more than 32", id="deep-block"
        ),
        pytest.param(bytes(range(256)) * 4, "binary file", id="binary"),
        pytest.param("scenarios: {s: {description: caf\u00e9}}\n".encode("latin-1"), "not UTF-8 text", id="latin-1"),
        pytest.param(b"# " + b"x" * MAX_FILE_BYTES + b"\n", "larger than 1024 KiB", id="too-large"),
        pytest.param(b"scenarios: [unclosed\n", "not valid YAML", id="syntax"),
        pytest.param(b"scenarios:\n  s: {a: 1}\n  s: {a: 2}\n", "duplicate key", id="duplicate"),
    ],
)
def test_malformed_files_give_a_scenario_error(tmp_path, content, match):
    f = tmp_path / "bad.yaml"
    f.write_bytes(content)
    with pytest.raises(ScenarioError, match=match):
        load_scenarios(f)


def test_deep_or_cyclic_python_data_is_refused():
    deep: dict = {}
    cur = deep
    for _ in range(5000):
        cur["a"] = {}
        cur = cur["a"]
    with pytest.raises(ScenarioError, match="nested more than"):
        load_scenarios({"scenarios": deep})
    cyc: dict = {"scenarios": {}}
    cyc["scenarios"]["s"] = cyc
    with pytest.raises(ScenarioError, match="nested"):
        load_scenarios(cyc)


def test_folders_and_unreadable_paths_are_named(tmp_path):
    with pytest.raises(ScenarioError, match="is a folder"):
        load_scenarios(tmp_path)


# =========================================================================== tracking poles
def test_gains_from_poles_and_back():
    g = gains_from_poles([-2, -3, -1 + 2j, -1 - 2j])
    np.testing.assert_allclose(g[::-1], np.poly([-2, -3, -1 + 2j, -1 - 2j])[1:].real)  # constant term first
    np.testing.assert_allclose(np.sort_complex(gain_poles(g)), np.sort_complex([-3, -2, -1 - 2j, -1 + 2j]), atol=1e-9)
    with pytest.raises(ValueError, match=r"not in the open left half-plane"):
        gains_from_poles([-1, 0.5])
    with pytest.raises(ValueError, match=r"not in the open left half-plane"):
        gains_from_poles([-1, 0])
    with pytest.raises(ValueError, match=r"has no conjugate"):
        gains_from_poles([-1 + 1j, -1 + 1j])
    with pytest.raises(ValueError, match=r"non-empty list of finite"):
        gains_from_poles([])


def test_reversed_gains_are_refused_and_name_both_orders():
    for poles in ([-10, -10, -10], [-10, -10, -10, -10], [-2, -2, -2, -2], [-10, -10]):
        good = gains_from_poles(poles)
        check_gain_order(good)  # the intended order passes
        rev = good[::-1]
        assert np.all(gain_poles(rev).real < 0)  # the reversed list is Hurwitz: the stability check alone passes it
        with pytest.raises(ValueError, match=r"looks reversed.*tracking_poles") as info:
            check_gain_order(rev)
        assert "spread" in str(info.value)
    # the paper's gains, and deliberately spread designs whose reversal is no tidier, pass
    for gains in ([40, 70, 50, 12], [2, 1], [200, 201], list(gains_from_poles([-1, -2, -30]))):
        check_gain_order(gains)


def _three_level_file(tmp_path, tracking: str):
    def pair():
        x, y, vx, vy, ax, ay = sp.symbols("x y vx vy ax ay", real=True)
        return ControlAffineSystem(
            [x, y, vx, vy], [ax, ay], [vx, vy, 0, 0], [[0, 0], [0, 0], [1, 0], [0, 1]], [x, y], name="pair"
        )

    register_model("test.security.pair", pair, replace=True)
    lines = [
        "scenarios:",
        "  s:",
        "    model: test.security.pair",
        "    architecture: three-level",
        "    decay: 1",
        *(f"    {t}" for t in tracking.split("\n")),
        "    x0: [0, 0, 0, 0]",
        "    t_span: [0, 1]",
        "    plan: {kind: straight_line, z0: [0, 0], zf: [1, 1]}",
        "    solver: {method: RK45, t_eval: 11}",
    ]
    text = "\n".join(lines) + "\n"
    return _write(tmp_path, text)


def test_tracking_poles_in_a_scenario_place_the_gains_and_the_report_prints_them(tmp_path):
    f = _three_level_file(tmp_path, 'tracking_poles: {x: [-2, -3], y: ["-1+2j", "-1-2j"]}')
    sc = load_scenarios(f)["s"]
    assert sc.tracking_gains is None and sc.tracking_poles["y"] == ("-1+2j", "-1-2j")
    assert load_scenarios({"scenarios": {"s": sc.to_dict()}})["s"] == sc  # data form round trip
    ctl = sc.build().controller
    np.testing.assert_allclose(ctl.tracking_gains[0], [6.0, 5.0])  # (s + 2)(s + 3) = s^2 + 5 s + 6
    np.testing.assert_allclose(ctl.tracking_gains[1], [5.0, 2.0])  # (s + 1)^2 + 4 = s^2 + 2 s + 5
    res = run_file(f, tmp_path / "out", stream=None)
    assert res["s"].ok
    report = (tmp_path / "out" / "report.md").read_text()
    assert "tracking loops (eq. 12) place the poles x: [-3, -2]; y: [-1-2j, -1+2j]" in report
    given = _three_level_file(tmp_path, "tracking_gains: [6, 5]")
    run_file(given, tmp_path / "out2", stream=None)
    assert "place the poles x: [-3, -2]; y: [-3, -2]" in (tmp_path / "out2" / "report.md").read_text()


@pytest.mark.parametrize(
    ("tracking", "match"),
    [
        ("tracking_gains: [100, 20]", None),  # poles at -10: fine
        ("tracking_gains: [20, 100]", r"tracking_gains: ValueError: tracking gains \[20.0, 100.0\].*looks reversed"),
        ("tracking_poles: [-2, 1]", r"tracking_poles: ValueError: .*open left half-plane"),
        ('tracking_poles: ["-1+1j", -2]', r"tracking_poles: ValueError: .*no conjugate"),
        ('tracking_poles: ["-1+2i", "-1-2i"]', r"tracking_poles\[0\]: expected a pole"),
        ("tracking_poles: [-2, -3, -4]", r"tracking_poles: has 3 poles, but the chain of 'x' has relative degree 2"),
        ("tracking_poles: [-2, -3]\ntracking_gains: [6, 5]", "give tracking_gains or tracking_poles, not both"),
    ],
)
def test_tracking_fields_are_validated(tmp_path, tracking, match):
    f = _three_level_file(tmp_path, tracking)
    if match is None:
        assert load_scenarios(f)["s"].build().controller.tracking_gains[0].tolist() == [100.0, 20.0]
        return
    with pytest.raises(ScenarioError, match=match):
        load_scenarios(f)["s"].build()


def test_three_level_controller_takes_poles_or_gains_not_both(tmp_path):
    from hierflat.controllers import ThreeLevelController

    built = load_scenarios(_three_level_file(tmp_path, "tracking_poles: [-2, -3]"))["s"].build()
    lin, sf, plan = built.linearization, built.simulation_function, built.plan
    by_poles = ThreeLevelController(lin, sf, plan, tracking_poles={"x": [-4, -5], "y": [-1 + 1j, -1 - 1j]})
    np.testing.assert_allclose(by_poles.tracking_gains[0], [20.0, 9.0])
    np.testing.assert_allclose(by_poles.tracking_gains[1], [2.0, 2.0])
    np.testing.assert_allclose(np.sort_complex(by_poles.tracking_poles[1]), [-1 - 1j, -1 + 1j], atol=1e-12)
    by_gains = ThreeLevelController(lin, sf, plan, [20.0, 9.0])
    np.testing.assert_allclose(by_gains.tracking_poles[0].real, [-5.0, -4.0])
    with pytest.raises(TypeError, match="give exactly one"):
        ThreeLevelController(lin, sf, plan, [20.0, 9.0], tracking_poles=[-4, -5])
    with pytest.raises(TypeError, match="give exactly one"):
        ThreeLevelController(lin, sf, plan)
    with pytest.raises(ValueError, match="looks reversed"):
        ThreeLevelController(lin, sf, plan, [20.0, 100.0])  # poles at -10, listed highest order first
    with pytest.raises(ValueError, match="relative degree 2: give 2 poles"):
        ThreeLevelController(lin, sf, plan, tracking_poles=[-1, -2, -3])


def test_read_yaml_applies_the_same_bounds(tmp_path):
    from hierflat.scenario import read_yaml

    assert read_yaml(_write(tmp_path, "decay: [1, 3, 1e1]\n", "grid.yaml")) == {"decay": [1, 3, 10.0]}
    with pytest.raises(ScenarioError, match="anchors and aliases"):
        read_yaml(_write(tmp_path, BILLION_LAUGHS, "grid.yaml"))
    with pytest.raises(ScenarioError, match="YAML tag"):
        read_yaml(_write(tmp_path, "decay: !!python/tuple [1, 2]\n", "grid.yaml"))


def test_utf16_file_is_named_as_such(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_bytes(SCENARIO.format(model="unicycle", params="{}").encode("utf-16"))
    with pytest.raises(ScenarioError, match="UTF-16 or UTF-32 encoded text.*save it as UTF-8"):
        load_scenarios(f)
