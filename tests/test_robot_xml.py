"""Robot files (omni_env.robot_xml): SimTwo's Omni3 style into RobotParams, errors with lines."""

import dataclasses
import math
from pathlib import Path

import pytest

from omni_env.errors import WorldFormatError
from omni_env.robot import IRParams, VisionParams, default_robot
from omni_env.robot_xml import load_robot, parse_robot, robot_to_xml, write_robot_xml

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_omni3_is_the_default_robot():
    assert load_robot(ROOT / "worlds" / "robots" / "omni3.xml") == default_robot()


def test_write_and_reload(tmp_path):
    base = default_robot()
    odd = dataclasses.replace(
        base,
        name="custom",
        body_radius=0.11,
        period=0.02,
        wheels=dataclasses.replace(base.wheels, radius=0.05, angles=(0.0, 2.0, 4.0), ppr=512,
                                   slip_std=0.01),
        sensors=(IRParams(0.1, 0.0, 0.3, d_max=0.8, adc_bits=10, samples=4),
                 IRParams(-0.1, 0.02, 0.3, var_k=1e-4)),  # a pair: parallel beams
        pairs=((1, 0),),
        vision=VisionParams(latency=0.1, noise_xy=0.004, noise_theta=0.02),
    )
    path = write_robot_xml(odd, tmp_path / "r.xml", comment="two\nlines")
    assert load_robot(path) == odd
    assert robot_to_xml(load_robot(path), comment="two\nlines").encode() == path.read_bytes()


SIMTWO_STYLE = """\
<?xml version="1.0" ?>
<robot>
  <kind value='omni3'/>
  <defines><const name='r' value='0.04'/></defines>
  <solids><cylinder><ID value='1'/><mass value='1.8'/></cylinder></solids>
  <wheels>
    <default>
      <omni/>
      <tyre mass='0.8' radius='r' width='0.03' centerdist='0.09'/>
      <axis angle='0'/>
      <motor ri='0.3' ki='2.4e-2' vmax='12' imax='4' active='1'/>
      <gear ratio='12'/>
      <encoder ppr='1000' mean='0' stdev='0'/>
      <controller mode='pidspeed' kp='0.2' ki='0' kd='0.01' kf='0.05' active='1' period='10'/>
    </default>
    <wheel><axis angle='-60'/></wheel>
    <wheel><axis angle='60'/></wheel>
    <wheel><axis angle='180'/></wheel>
  </wheels>
  <shells><cuboid><size x='0.01' y='0.2' z='0.05'/></cuboid></shells>
  <sensors>
    <IRSharp>
      <beam length='0.8' initial_width='0.01' final_width='0.015'/>
      <pos x='0.3' y='0' z='0'/>
      <rot_deg x='0' y='0' z='0'/>
      <noise var_k='3e-5' var_d='3e-5' offset='0.1881' gain='4.6779'/>
      <color_rgb r='128' g='0' b='128'/>
    </IRSharp>
    <IRSharp><pos x='0'y='0.3'/><rot_deg z='90'/></IRSharp>
  </sensors>
</robot>
"""


def test_simtwo_style_file():
    r = parse_robot(SIMTWO_STYLE)
    assert r.name == "omni3"
    assert r.wheels == default_robot().wheels  # same base as SimTwo's Omni3
    assert [s.angle for s in r.sensors] == [0.0, math.pi / 2]
    assert (r.sensors[1].x, r.sensors[1].y) == (0.0, 0.3)
    assert r.pairs == ()  # no <pair> tags: no pairs
    assert r.body_radius == default_robot().body_radius


def test_partial_file_keeps_defaults():
    r = parse_robot('<robot name="x"><body radius="0.12"/></robot>', "x.xml")
    assert r == dataclasses.replace(default_robot(), name="x", body_radius=0.12)
    assert parse_robot("<robot/>", "dir/bot.xml").name == "bot"


def sensors(*inner: str) -> str:
    return "<robot>\n<sensors>\n" + "\n".join(inner) + "\n</sensors>\n</robot>\n"


IR = '<IRSharp><pos x="0" y="0"/></IRSharp>'
IRS = [f'<IRSharp><pos x="0" y="{0.02 * k:g}"/></IRSharp>' for k in range(3)]  # pairable

ERRORS = [
    ("<robot>\n<wheels>\n<wheel><axis angle_deg='0'/></wheel>\n</wheels>\n</robot>", 2,
     "expected 3 <wheel> tags"),
    (("<robot><wheels>\n<wheel><axis angle_deg='0'/></wheel>\n"
      "<wheel><axis angle_deg='120'/></wheel>\n"
      "<wheel><axis angle_deg='240'/><tyre radius='0.05' centerdist='0.09'/></wheel>\n"
      "</wheels></robot>"), 4, "differs from the first one"),
    ("<robot><wheels>\n<wheel/>\n</wheels></robot>", 2, "needs <axis angle_deg"),
    ("<robot><wheels>\n<encoder ppr='10.5'/>\n</wheels></robot>", 2, "must be an integer"),
    ("<robot><wheels>\n<tyre radius='0'\n centerdist='1'/>\n</wheels></robot>", 2,
     "radius= of <tyre> must be in [0.005, 0.5] m, got 0"),
    ("<robot><wheels>\n<tyre radius='0.04'/>\n</wheels></robot>", 2,
     "needs the numeric attribute centerdist="),
    ("<robot><wheels>\n<motor tau='0.01' speed='1'/>\n</wheels></robot>", 2,
     "unknown attribute speed="),
    (sensors(*IRS[:2], '<pair left="0" right="2"/>'), 5, "index 2 out of range"),
    (sensors(*IRS, '<pair left="0" right="1"/>', '<pair left="2" right="1"/>'), 7,
     "sensor 1 already belongs to the pair at line 6"),
    (sensors(IR, '<pair left="0" right="0"/>'), 4, "two different sensors"),
    (sensors(IR, IR, '<pair left="0" right="1"/>'), 5, "0 mm apart across their beams"),
    (sensors(IRS[0], '<IRSharp><pos x="0" y="0.02"/><rot_deg z="90"/></IRSharp>',
             '<pair left="0" right="1"/>'), 5, "are not parallel"),
    (sensors('<IRSharp><pos x="0" y="0"/>', '<range min="0.5" max="0.1"/></IRSharp>'), 4,
     "min < max"),
    (sensors('<IRSharp><pos x="0" y="0"/>', '<noise var_k="1" var_d="1" offset="0" gain="-4"/>',
             "</IRSharp>"), 4, "gain= of <noise> must be in [0.001, 1000]"),
    # the ranges that keep a robot file from breaking the env later (issue 17)
    ("<robot><wheels>\n<motor loop_dt='1e-6'/>\n</wheels></robot>", 2,
     "loop_dt= of <motor> must be in [0.0001, 0.1] s"),
    ("<robot>\n<control period='100'/>\n</robot>", 2, "period= of <control> must be in"),
    ("<robot><wheels><motor loop_dt='0.0001'/></wheels>\n<control period='1'/>\n</robot>", 2,
     "= 10000 speed-loop steps per period: expected a whole number from 1 to 1000"),
    ("<robot><wheels>\n<slip std='1e300'/>\n</wheels></robot>", 2, "std= of <slip> must be in"),
    ("<robot>\n<vision latency='0.5' noise_xy='0.003' noise_theta='0.01'/>\n</robot>", 2,
     "latency= of <vision> must be in [0, 0.4] s"),
    ("<robot>\n<vision latency='0.06' noise_xy='-0.003' noise_theta='0.01'/>\n</robot>", 2,
     "noise_xy= of <vision> must be in [0, 0.1] m"),
    ("<robot>\n<vision latency='0.06' noise_xy='0.003' noise_theta='nan'/>\n</robot>", 2,
     "noise_theta="),
    ("<robot>\n<vision latency='0.06' noise_xy='0.003'/>\n</robot>", 2, "noise_theta"),
    ("<robot>\n<vision latency='0.06' noise_xy='0.003' noise_theta='0' fps='25'/>\n</robot>", 2,
     "unknown attribute fps="),
    ("<robot><wheels>\n<tyre radius='0.04' centerdist='1e-300'/>\n</wheels></robot>", 2,
     "centerdist= of <tyre> must be in [0.01, 2] m"),
    (sensors('<IRSharp><pos x="0" y="0"/><adc vref="2.56" bits="1000" samples="10"/></IRSharp>'),
     3, "bits= of <adc> must be <= 16"),
    (sensors('<IRSharp><pos x="0" y="0"/><adc vref="2.56" bits="8" samples="1e9"/></IRSharp>'),
     3, "samples= of <adc> must be <= 1000"),
    (sensors('<IRSharp><pos x="0" y="0"/><adc vref="2.56" bits="12" samples="100"/></IRSharp>'),
     3, "more than the 65535 a telemetry frame carries"),
    ("<robot><wheels><tyre radius='0.04' centerdist='0.09'/>\n"
     + "<wheel><axis angle_deg='60'/></wheel>\n" * 2
     + "<wheel><axis angle_deg='60'/></wheel></wheels></robot>", 3,
     "wheel axes 0 and 1 are 0 deg apart"),
    (("<robot><wheels><tyre radius='0.04' centerdist='0.09'/>\n"
      "<wheel><axis angle_deg='0'/></wheel>\n<wheel><axis angle_deg='20'/></wheel>\n"
      "<wheel><axis angle_deg='40'/></wheel></wheels></robot>"), 1, "condition number"),
    (sensors('<IRSharp><pos x="0" y="0"/>', '<rot_deg x="10" z="0"/></IRSharp>'), 4,
     "rot_deg x= must be 0"),
    (sensors('<IRSharp><lens/></IRSharp>'), 3, "unknown tag <lens> in <IRSharp>"),
    (sensors('<IRSharp><rot_deg z="0"/></IRSharp>'), 3, "<IRSharp> needs <pos"),
    (sensors('<IRSharp><pos x="0" y="0"/><adc vref="2.56" bits="8"/></IRSharp>'), 3,
     "samples="),
    ("<robot>\n<body radius='big'/>\n</robot>", 2, "undefined name 'big'"),
    ("<robot>\n<camera/>\n</robot>", 2, "unknown tag <camera> in <robot>"),
    ("<?xml version='1.0'?>\n<scene/>", 2, "root element <robot>"),
    ("<robot>\n<body radius='0.1'>\n</robot>", 3, "malformed XML"),
]


@pytest.mark.parametrize(("text", "line", "fragment"), ERRORS)
def test_errors_name_file_and_line(tmp_path, text, line, fragment):
    path = tmp_path / "bot.xml"
    path.write_text(text)
    with pytest.raises(WorldFormatError) as info:
        load_robot(path)
    assert (info.value.path, info.value.line) == (path, line), str(info.value)
    assert fragment in str(info.value)


def test_missing_robot_file(tmp_path):
    with pytest.raises(WorldFormatError, match="cannot read file"):
        load_robot(tmp_path / "none.xml")
