"""Scene files (omni_env.world_xml): layout, SimTwo quirks, defines, references, and errors that
name the file and the exact line."""

import dataclasses
import math
import textwrap

import numpy as np
import pytest

from omni_env.errors import WorldFormatError
from omni_env.robot import default_robot
from omni_env.world_xml import (
    load_world,
    parse_world,
    parse_xml,
    repair_attribute_spacing,
    write_world_xml,
)

# a 2 x 1 m box of four walls 0.1 m thick (inner faces x = 0, 2 and y = 0, 1)
BOX = """\
    <cuboid><size x="2.2" y="0.1"/><pos x="1" y="-0.05"/></cuboid>
    <cuboid><size x="2.2" y="0.1"/><pos x="1" y="1.05"/></cuboid>
    <cuboid><size x="0.1" y="1"/><pos x="-0.05" y="0.5"/></cuboid>
    <cuboid><size x="0.1" y="1"/><pos x="2.05" y="0.5"/></cuboid>"""


def scene(obstacles: str = "", robot: str = '<pos x="0.5" y="0.5"/>', extra: str = "") -> str:
    return (
        '<?xml version="1.0"?>\n<scene name="t">\n  <obstacles>\n'
        + BOX + "\n" + textwrap.indent(textwrap.dedent(obstacles).strip("\n"), "    ")
        + "\n  </obstacles>\n  <robot>\n    " + robot + "\n  </robot>\n" + extra + "</scene>\n"
    )


def marked_line(text: str, marker: str = "<!--ERR-->") -> int:
    """1-based line of the (single) marker comment in ``text``."""
    (k,) = [i for i, s in enumerate(text.splitlines()) if marker in s]
    return k + 1


def expect_error(tmp_path, text: str, fragment: str, name: str = "scene.xml", line=None):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(WorldFormatError) as info:
        load_world(path)
    err = info.value
    want = marked_line(text) if line is None else line
    assert err.line == want, str(err)
    assert err.path == path
    assert str(err).startswith(f"{path}:{want}: ")
    assert fragment in str(err), str(err)
    return err


# --- errors, each at its exact line --------------------------------------------------------------

M = " <!--ERR-->"  # marks the line the error must name
SP = '<size x="0.1" y="0.1"/><pos x="1" y="0.5"/>'  # a valid size and centre
ROUTE = ('  <route>\n    <waypoint x="1" y="0.5"/>\n'
         f'    <waypoint x="1.95" y="0.5"/>{M}\n  </route>\n')


def _before_obstacles(tag: str) -> str:
    return scene().replace("  <obstacles>\n", f"  {tag}{M}\n  <obstacles>\n")


ERROR_CASES = {
    "mismatched end tag": (scene(f"<cuboid>{SP}</cubiod>{M}"), "malformed XML"),
    "unknown tag in obstacles": (scene(f'<sphere radius="0.1"/>{M}'), "unknown tag <sphere>"),
    "unknown tag in cuboid": (scene(f'<cuboid>{SP}\n<colour r="1"/></cuboid>{M}'),
                              "expected <ID>, <size>"),
    "unknown attribute": (scene(f'<cuboid><size x="0.1" y="0.1" w="2"/>{M}\n'
                                '<pos x="1" y="0.5"/></cuboid>'), "unknown attribute w="),
    "missing attribute": (scene(f'<cuboid><size x="0.1"/><pos x="1" y="0.5"/></cuboid>{M}'),
                          "needs the numeric attribute y="),
    "non-numeric attribute": (scene(f'<cuboid><size x="0.1" y="0.1"/><pos x="1.2.3" y="0.5"/>'
                                    f"</cuboid>{M}"), "x= of <pos>: expected a number"),
    "undefined name": (scene(f'<cuboid><size x="0.1" y="0.1"/><pos x="W/2" y="0.5"/></cuboid>{M}'),
                       "undefined name 'W'"),
    "zero size": (scene(f'<cuboid>\n<size x="0" y="0.1"/>{M}\n<pos x="1" y="0.5"/></cuboid>'),
                  "block size x= must be positive, got 0"),
    "negative size": (scene(f'<cuboid><size x="0.1" y="-0.2" z="0.1"/>{M}\n'
                            '<pos x="1" y="0.5"/></cuboid>'), "must be positive, got -0.2"),
    "rotation not a multiple of 90": (scene(f'<cuboid>{SP}\n  <rot_deg z="45"/>{M}\n</cuboid>'),
                                      "multiple of 90 degrees (walls are axis-aligned), got 45"),
    "tilted block": (scene(f'<cuboid>{SP}\n  <rot_deg x="90" z="0"/>{M}\n</cuboid>'),
                     "rot_deg x= must be 0"),
    "missing pos": (scene(f'<cuboid><size x="0.1" y="0.1"/></cuboid>{M}'), "<cuboid> needs <pos"),
    "duplicate size": (scene(f'<cuboid>{SP}\n<size x="1" y="1"/></cuboid>{M}'),
                       "duplicate <size>"),
    "start pose inside a wall": (scene(robot=f'<pos x="0.05" y="0.5"/>{M}'),
                                 "start pose (0.05, 0.5) is inside a wall: 0.050 m"),
    "start pose outside the arena": (scene(robot=f'<pos x="3" y="0.5"/>{M}'),
                                     "outside the arena"),
    "start pose missing": (scene(robot='<rot_deg z="0"/>').replace("<robot>", f"<robot>{M}"),
                           "<robot> needs a start position"),
    "waypoint inside a wall": (scene(extra=ROUTE), "waypoint (1.95, 0.5) is inside a wall"),
    "goal outside the arena": (scene(extra=f'  <goal x="1" y="-0.3"/>{M}\n'),
                               "goal (1, -0.3) is outside the arena"),
    "empty file=": (_before_obstacles('<obstacles file=""/>'), "is empty"),
    "missing obstacles file": (_before_obstacles('<obstacles file="nope.xml"/>'),
                               "file 'nope.xml' referenced by <obstacles> not found"),
    "missing robot file": (scene().replace("  <robot>", f'  <robot file="robots/none.xml">{M}'),
                           "file 'robots/none.xml' referenced by <robot> not found"),
    "body without file=": (scene(robot=f'<pos x="0.5" y="0.5"/>\n    <body/>{M}'),
                           "<body> needs the numeric attribute radius="),
    "empty obstacles": ((f'<scene>\n  <obstacles/>{M}\n  <robot><pos x="0" y="0"/></robot>\n'
                         "</scene>\n"), "needs file= or <cuboid>"),
    "wrong root": (f'<?xml version="1.0"?>\n<world>{M}\n</world>\n', "root element <scene>"),
    "bad const name": (_before_obstacles('<defines><const name="2w" value="1"/></defines>'),
                       "not a valid name"),
    "unknown scene tag": (scene(extra=f"  <lights/>{M}\n"), "unknown tag <lights> in <scene>"),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_error_names_file_and_line(tmp_path, case):
    text, fragment = ERROR_CASES[case]
    expect_error(tmp_path, text, fragment)


def test_at_least_twelve_error_cases():
    assert len(ERROR_CASES) >= 12


def test_malformed_xml_unclosed_root(tmp_path):
    text = '<scene>\n  <obstacles>\n'
    expect_error(tmp_path, text, "malformed XML: no element found", line=3)


def test_error_inside_obstacles_file_names_that_file(tmp_path):
    (tmp_path / "walls.xml").write_text(
        '<obstacles>\n  <cuboid><size x="1" y="1"/><pos x="1" y="1"/></cuboid>\n'
        '  <cuboid><size x="1" y="q"/><pos x="1" y="1"/></cuboid>\n</obstacles>\n')
    (tmp_path / "scene.xml").write_text(
        '<scene>\n  <obstacles file="walls.xml"/>\n  <robot><pos x="0" y="0"/></robot>\n</scene>\n')
    with pytest.raises(WorldFormatError) as info:
        load_world(tmp_path / "scene.xml")
    assert info.value.path == tmp_path / "walls.xml"
    assert info.value.line == 3
    assert "undefined name 'q'" in str(info.value)


def test_error_inside_robot_file_names_that_file(tmp_path):
    (tmp_path / "bot.xml").write_text('<robot>\n  <body radius="-1"/>\n</robot>\n')
    text = scene().replace("<robot>", '<robot file="bot.xml">')
    (tmp_path / "scene.xml").write_text(text)
    with pytest.raises(WorldFormatError) as info:
        load_world(tmp_path / "scene.xml")
    assert (info.value.path, info.value.line) == (tmp_path / "bot.xml", 2)
    assert "radius= of <body> must be in [0.01, 2] m" in str(info.value)


def test_start_check_uses_the_robot_given(tmp_path):
    # 0.15 m from the west wall: fine for the default body (0.09 m), not for a 0.2 m one
    text = scene(robot='<pos x="0.15" y="0.5"/>')
    (tmp_path / "s.xml").write_text(text)
    load_world(tmp_path / "s.xml")
    big = dataclasses.replace(default_robot(), body_radius=0.2)
    with pytest.raises(WorldFormatError, match="inside a wall"):
        load_world(tmp_path / "s.xml", robot=big)


def test_robot_given_replaces_the_files_robot(tmp_path):
    # a robot file omni-nav cannot model (two wheels) is not read when a robot is handed in
    (tmp_path / "diff.xml").write_text(
        "<robot><wheels><wheel><axis angle='90'/></wheel><wheel><axis angle='-90'/></wheel>"
        "</wheels></robot>")
    (tmp_path / "s.xml").write_text(scene().replace("<robot>", '<robot file="diff.xml">'))
    with pytest.raises(WorldFormatError, match="expected 3 <wheel> tags"):
        load_world(tmp_path / "s.xml")
    assert load_world(tmp_path / "s.xml", robot=default_robot()).robot == default_robot()


def test_missing_world_file(tmp_path):
    with pytest.raises(WorldFormatError, match="cannot read file"):
        load_world(tmp_path / "absent.xml")


# --- what loads ----------------------------------------------------------------------------------


def test_scene_layout(tmp_path):
    text = scene(
        '<cuboid><ID value="pillar"/><size x="0.2" y="0.4" z="0.3"/><pos x="1" y="0.5" z="0.15"/>'
        '<rot_deg x="0" y="0" z="90"/><color_rgb r="10" g="20" b="30"/><imovable/></cuboid>',
        robot='<pos x="0.4" y="0.3" z="0"/><rot_deg z="270"/>',
        extra='  <route><waypoint x="1.7" y="0.3"/><waypoint x="1.7" y="0.7"/></route>\n'
              '  <goal x="1.7" y="0.7"/>\n')
    path = tmp_path / "s.xml"
    path.write_text(text)
    w = load_world(path)
    assert w.name == "t" and w.source == path
    assert len(w.blocks) == 5
    p = w.blocks[4]
    assert (p.cx, p.cy, p.sx, p.sy, p.cz, p.sz) == (1, 0.5, 0.4, 0.2, 0.15, 0.3)  # x, y swapped
    assert p.color == (10, 20, 30) and p.id == "pillar" and p.line == marked_line(
        text.replace('<ID value="pillar"/>', '<!--ERR-->'))
    assert w.start[:2].tolist() == [0.4, 0.3]
    assert w.start[2] == pytest.approx(-math.pi / 2)  # 270 deg wrapped to (-pi, pi]
    assert w.route.tolist() == [[1.7, 0.3], [1.7, 0.7]]
    assert w.goal.tolist() == [1.7, 0.7]
    assert w.robot == default_robot()
    # the map: the box's 4 inner faces plus the pillar's 4 faces, outer faces of the box: 4
    assert len(w.walls) == 12


def test_block_defaults_height_and_centre():
    w = parse_world(scene())
    b = w.blocks[0]
    assert (b.sz, b.cz) == (0.15, 0.075)
    assert w.source is None and w.name == "t"


def test_defines_with_expressions():
    text = scene('<cuboid><size x="2*r" y="2*r"/><pos x="W/2" y="-w + 0.51"/></cuboid>').replace(
        '<scene name="t">',
        '<scene name="t">\n  <defines>\n    <const name="W" value="2"/>\n'
        '    <const name="r" value="0.05"/>\n    <const name="w" value="r/5"/>\n  </defines>')
    b = parse_world(text).blocks[4]
    assert (b.cx, b.cy) == (1.0, pytest.approx(0.5))
    assert (b.sx, b.sy) == (pytest.approx(0.1), pytest.approx(0.1))


def test_obstacles_file_relative_with_its_own_and_inherited_defines(tmp_path):
    sub = tmp_path / "parts"
    sub.mkdir()
    (sub / "walls.xml").write_text(textwrap.dedent("""\
        <?xml version="1.0"?>
        <obstacles>
          <defines><const name="t" value="0.1"/></defines>
          <cuboid><size x="W + 2*t" y="t"/><pos x="W/2" y="-t/2"/></cuboid>
          <cuboid><size x="W + 2*t" y="t"/><pos x="W/2" y="1 + t/2"/></cuboid>
          <cuboid><size x="t" y="1"/><pos x="-t/2" y="0.5"/></cuboid>
          <cuboid><size x="t" y="1"/><pos x="W + t/2" y="0.5"/></cuboid>
        </obstacles>
    """))
    (tmp_path / "scene.xml").write_text(
        '<scene>\n<defines><const name="W" value="2"/></defines>\n'
        '<obstacles file="parts/walls.xml"/>\n<robot><pos x="1" y="0.5"/></robot>\n</scene>\n')
    w = load_world(tmp_path / "scene.xml")
    assert w.name == "scene"
    assert w.bounds == pytest.approx((-0.1, -0.1, 2.1, 1.1))
    assert [b.line for b in w.blocks] == [4, 5, 6, 7]  # lines in walls.xml
    ref = parse_world(scene())
    np.testing.assert_allclose(w.walls.lines, ref.walls.lines, atol=1e-12)


SIMTWO_OBSTACLES = """\
<?xml version="1.0" ?>
<obstacles>
   <!-- LINHA '33' y='0'x='1' -->
   <cuboid>
   <imovable/>
   <size x='2.88'y='0.012'z='0.05'/>
   <pos x='1.44'y='0'z='0.025'/>
   <rot_deg x='0' y='0' z='0'/>
   <color_rgb r='128' g='0' b='0'/>
   </cuboid>
   <cuboid>
   <size x='2.88'y='0.012'z='0.05'/>
   <pos x='1.44'y='0.72'z='0.025'/>
   <rot_deg x='0' y='0' z='0'/><color_rgb r='128' g='0' b='0'/>
   </cuboid>
   <cuboid><size x='0.72'y='0.012'z='0.05'/><pos x='0'y='0.36'z='0.025'/><rot_deg x='0'y='0'z='90'/>
   </cuboid>
   <cuboid><size x='0.012'y='0.72'z='0.05'/><pos x='2.88'y='0.36'z='0.025'/><texture name='x'/>
   </cuboid>
   <cuboid><size x='0.012'y='0.72'z='0.05'/><pos x='1.44'y='0.36'z='0.025'/><bad/></cuboid>
</obstacles>
"""


def test_simtwo_attribute_quirk_and_scene(tmp_path):
    text = SIMTWO_OBSTACLES.replace("<bad/>", "")
    (tmp_path / "obstacles.xml").write_text(text)
    (tmp_path / "Omni3.xml").write_text(
        "<robot><kind value='omni3'/><body radius='0.09'/></robot>\n")
    (tmp_path / "scene.xml").write_text(textwrap.dedent("""\
        <?xml version="1.0" ?>
        <scene>
            <robot>
                <ID name='Omni3'/>
                <pos x='0.3'y='0.36' z='0'/>
                <rot_deg x='0' y='0' z='90'/>
                <body file='Omni3.xml'/>
            </robot> -->
            <things file='things.xml'/>
            <obstacles file='obstacles.xml'/>
        </scene>
    """))
    w = load_world(tmp_path / "scene.xml")
    assert len(w.blocks) == 5
    assert (w.blocks[0].sx, w.blocks[0].sy, w.blocks[0].sz) == (2.88, 0.012, 0.05)
    assert (w.blocks[2].sx, w.blocks[2].sy) == (0.012, 0.72)  # rotated by 90
    assert w.start.tolist() == [0.3, 0.36, pytest.approx(math.pi / 2)]
    assert w.robot.name == "omni3"


def test_simtwo_quirk_keeps_line_numbers(tmp_path):
    (tmp_path / "obstacles.xml").write_text(SIMTWO_OBSTACLES)
    (tmp_path / "scene.xml").write_text(
        "<scene><obstacles file='obstacles.xml'/><robot><pos x='1'y='0.2'/></robot></scene>")
    with pytest.raises(WorldFormatError) as info:
        load_world(tmp_path / "scene.xml")
    assert info.value.line == 20 and "unknown tag <bad>" in str(info.value)


def test_repair_attribute_spacing():
    src = "<a x='1'y=\"2\"z='3'>\n<!-- c='1'd='2' -->t='1'u='2'\n<b q='1'r='2'/></a>"
    fixed = repair_attribute_spacing(src)
    assert fixed == ("<a x='1' y=\"2\" z='3'>\n<!-- c='1'd='2' -->t='1'u='2'\n"
                     "<b q='1' r='2'/></a>")
    root = parse_xml(src)
    assert root.attrs == {"x": "1", "y": "2", "z": "3"}
    assert root.children[0].attrs == {"q": "1", "r": "2"} and root.children[0].line == 3
    assert repair_attribute_spacing("<a x='>'y='1'/>") == "<a x='>' y='1'/>"


def test_inline_robot():
    text = scene(robot='<pos x="0.5" y="0.5"/>\n    <body radius="0.12"/>\n'
                       '    <wheels><tyre radius="0.05" centerdist="0.1"/></wheels>')
    w = parse_world(text)
    assert w.robot.body_radius == 0.12
    assert (w.robot.wheels.radius, w.robot.wheels.center_dist) == (0.05, 0.1)
    assert w.robot.sensors == default_robot().sensors


def test_robot_file_and_inline_conflict(tmp_path):
    (tmp_path / "bot.xml").write_text("<robot/>")
    text = scene(robot='<pos x="0.5" y="0.5"/>\n    <body radius="0.1"/> <!--ERR-->').replace(
        "<robot>", '<robot file="bot.xml">')
    expect_error(tmp_path, text, "given inline while the robot comes from")


def test_write_and_reload_is_identical(tmp_path):
    text = scene(
        '<cuboid><ID value="p &amp; q"/><size x="0.2" y="0.4"/><pos x="1" y="0.5"/>'
        '<color_rgb r="10" g="20" b="30"/></cuboid>',
        robot='<pos x="0.4" y="0.3"/><rot_deg z="30"/>\n<body radius="0.1"/>',
        extra='  <route><waypoint x="1.7" y="0.3"/></route>\n  <goal x="1.7" y="0.7"/>\n')
    w = parse_world(text)
    path = write_world_xml(w, tmp_path / "out" / "w.xml", comment="a -- comment")
    w2 = load_world(path)
    assert [dataclasses.replace(b, line=None) for b in w2.blocks] == [
        dataclasses.replace(b, line=None) for b in w.blocks]
    assert w2.blocks[4].id == "p & q"
    assert w2.robot == w.robot and w2.robot.body_radius == 0.1
    named = dataclasses.replace(w, robot=dataclasses.replace(w.robot, name="bot"))
    assert load_world(write_world_xml(named, tmp_path / "n.xml")).robot == named.robot
    assert w2.name == w.name
    np.testing.assert_array_equal(w2.start, w.start)
    np.testing.assert_array_equal(w2.route, w.route)
    np.testing.assert_array_equal(w2.goal, w.goal)
    np.testing.assert_array_equal(w2.walls.lines, w.walls.lines)
    # and writing again gives the same bytes
    assert b"<!-- a - - comment -->" in path.read_bytes()
    again = write_world_xml(w2, tmp_path / "w2.xml", comment="a -- comment")
    assert again.read_bytes() == path.read_bytes()


# -- untrusted files (issue 17): confinement, limits, hostile values -------------------------------

ROOM_BLOCKS = ('<cuboid><size x="2" y="0.02"/><pos x="1" y="0"/></cuboid>'
               '<cuboid><size x="2" y="0.02"/><pos x="1" y="1.2"/></cuboid>'
               '<cuboid><size x="0.02" y="1.2"/><pos x="0" y="0.6"/></cuboid>'
               '<cuboid><size x="0.02" y="1.2"/><pos x="2" y="0.6"/></cuboid>')


def _room(obstacles: str = f"<obstacles>{ROOM_BLOCKS}</obstacles>", robot: str = "<robot>") -> str:
    return (f'<scene>\n  {obstacles}\n  {robot}<pos x="0.5" y="0.5"/></robot>\n</scene>\n')


def test_file_references_stay_inside_the_worlds_folder(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "walls.xml").write_text(f"<obstacles>{ROOM_BLOCKS}</obstacles>")
    world_dir = tmp_path / "worlds"
    world_dir.mkdir()
    scene = world_dir / "s.xml"
    for ref in ("../outside/walls.xml", str(outside / "walls.xml")):
        scene.write_text(_room(f'<obstacles file="{ref}"/>'))
        with pytest.raises(WorldFormatError, match="resolves outside the world's folder") as e:
            load_world(scene)
        assert e.value.line == 2
        assert len(load_world(scene, allow_dirs=[outside]).blocks) == 4  # the caller allows it
    (world_dir / "link.xml").symlink_to(outside / "walls.xml")  # a symlink out is outside too
    scene.write_text(_room('<obstacles file="link.xml"/>'))
    with pytest.raises(WorldFormatError, match="resolves outside"):
        load_world(scene)


@pytest.mark.parametrize(("value", "fragment"), [
    ("1" * 400, "not finite"),
    ("1" * 400 + "+0", "too large"),
    ("1e-300", "block size x= must be in [0.0001, 1000] m"),
    ("1e308", "block size x= must be in"),
])
def test_hostile_sizes_are_clear_errors(tmp_path, value, fragment):
    p = tmp_path / "s.xml"
    p.write_text(_room(f'<obstacles>{ROOM_BLOCKS}\n<cuboid><size x="{value}" y="1"/>'
                       f'<pos x="5" y="5"/></cuboid></obstacles>'))
    with pytest.raises(WorldFormatError) as e:
        load_world(p)
    assert fragment in str(e.value) and e.value.line == 3


def test_hostile_positions_and_entities_are_clear_errors(tmp_path):
    p = tmp_path / "s.xml"
    p.write_text(_room(f'<obstacles>{ROOM_BLOCKS}\n<cuboid><size x="1" y="1"/>'
                       f'<pos x="1e308" y="5"/></cuboid></obstacles>'))
    with pytest.raises(WorldFormatError, match=r"x= of <pos> must be in \[-1000, 1000\] m"):
        load_world(p)
    p.write_text('<?xml version="1.0"?>\n<!DOCTYPE scene [\n<!ENTITY a "aaaaaaaaaa">\n'
                 '<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">\n]>\n' + _room())
    with pytest.raises(WorldFormatError, match="entities are not allowed") as e:
        load_world(p)
    assert e.value.line == 3


def test_a_40k_block_world_is_refused_at_once(tmp_path):
    import time

    blocks = "".join(f'<cuboid><size x="0.1" y="0.1"/><pos x="{i % 200}" y="{i // 200}"/>'
                     f"</cuboid>\n" for i in range(40_000))
    p = tmp_path / "big.xml"
    p.write_text(_room(f"<obstacles>\n{blocks}</obstacles>"))
    t0 = time.perf_counter()
    with pytest.raises(WorldFormatError, match="more than 5000 blocks") as e:
        load_world(p)
    assert time.perf_counter() - t0 < 10.0 and e.value.line == 5003  # the 5001st block


def test_oversized_files_are_refused(tmp_path):
    from omni_env.world_xml import MAX_FILE_BYTES

    p = tmp_path / "huge.xml"
    p.write_bytes(b"<scene>" + b" " * MAX_FILE_BYTES + b"</scene>")
    with pytest.raises(WorldFormatError, match="larger than 8 MB"):
        load_world(p)


def test_output_names_are_sanitized(tmp_path):
    from omni_env.safe_paths import inside, output_path, safe_filename

    for name in ("../../x", "/etc/passwd", "..", "a/../../b", "\x00", "C:\\win"):
        p = output_path(tmp_path / "out", name, ".png")
        assert inside(p, [tmp_path / "out"]) and p.parent == tmp_path / "out", name
        assert ".." not in p.name and "/" not in safe_filename(name)
    assert safe_filename("paper_maze") == "paper_maze" and safe_filename("../../x") == "x"


def test_an_oversized_maze_text_is_refused_before_building(tmp_path):
    p = tmp_path / "huge.txt"
    row = "o" + "---o" * 300
    cells = "|" + "   |" * 300
    p.write_text("\n".join([row, cells] * 300 + [row]) + "\n")
    with pytest.raises(WorldFormatError, match="a maze of about 300 x 300 cells: at most 10000"):
        load_world(p)
