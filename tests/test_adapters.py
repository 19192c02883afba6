"""Hardware adapters: the simulated adapter (digital twin) on real models, and the serial adapter
against a fake microcontroller on a pseudo-terminal, including one that stops answering."""

import subprocess
import sys
import time

import numpy as np
import pytest

from robots.adapters import AdapterFault, open_adapter
from robots.adapters.fake_device import FakeDevice
from robots.adapters.serial import SerialAdapter
from robots.adapters.sim import ActuatorGain, SimulatedAdapter, TipLoad, effect_from_spec
from robots.description import load_robot
from robots.errors import ModelInputError
from robots.models import get_model

ROBOT = load_robot("seed001-tdcr")
U = np.array([0.002, 0.001, -0.002, -0.001])


@pytest.mark.parametrize("model", ["cc", "ec"])
def test_sim_drives_a_product_model(model):
    sim = SimulatedAdapter(ROBOT, model)
    first = sim.connect()
    reference = get_model(model, ROBOT)
    assert np.allclose(first.actuators, reference.rest_actuation())
    sim.send(0, U)
    fb = sim.read()
    assert fb.seq == 0 and np.allclose(fb.actuators, U)
    assert np.allclose(fb.tip, reference.tip(U))


def test_hidden_effects_change_what_the_robot_does():
    model = get_model("cc", ROBOT)
    soft = SimulatedAdapter(ROBOT, "cc", effects=[ActuatorGain(0.8)])
    soft.connect()
    soft.send(0, U)
    assert np.allclose(soft.read().tip, model.tip(0.8 * U))
    load = TipLoad((0.0, -0.01, 0.0))
    loaded = SimulatedAdapter(ROBOT, "cc", effects=[load])
    loaded.connect()
    loaded.send(0, U)
    bb = ROBOT.backbone
    sag = 0.01 * bb.length**3 / (3 * bb.bending_stiffness)
    assert np.allclose(loaded.read().tip - model.tip(U), [0.0, -sag, 0.0])


def test_noise_and_lag_are_seeded_and_physical():
    a = SimulatedAdapter(ROBOT, "cc", noise_tip=1e-4, seed=3)
    b = SimulatedAdapter(ROBOT, "cc", noise_tip=1e-4, seed=3)
    a.connect(), b.connect()
    tips = []
    for k in range(200):
        a.send(k, U), b.send(k, U)
        ta, tb = a.read().tip, b.read().tip
        assert np.array_equal(ta, tb)
        tips.append(ta)
    assert 5e-5 < np.std(np.array(tips)[:, 0]) < 2e-4
    t = [0.0]
    lagged = SimulatedAdapter(ROBOT, "cc", lag_s=0.1, clock=lambda: t[0])
    lagged.connect()
    t[0] = 0.1
    lagged.send(0, U)
    t[0] = 0.2
    got = lagged.read().actuators
    assert np.allclose(got, U * (1 - np.exp(-1.0)))


def test_sim_that_stops_answering_raises_a_fault():
    sim = SimulatedAdapter(ROBOT, "cc", fail_after=3)
    sim.connect()
    for k in range(3):
        sim.send(k, U)
        sim.read()
    sim.send(3, U)
    with pytest.raises(AdapterFault, match="stopped answering"):
        sim.read()


def test_effect_specs_and_adapter_specs_fail_clearly():
    assert effect_from_spec("actuator_gain=0.7").gain == 0.7
    assert effect_from_spec("tip_load=0,-0.02,0").force == (0.0, -0.02, 0.0)
    with pytest.raises(ModelInputError, match="unknown; allowed"):
        effect_from_spec("gravity=1")
    with pytest.raises(ModelInputError, match="fx,fy,fz"):
        effect_from_spec("tip_load=1,2")
    with pytest.raises(ModelInputError, match="allowed: dynamixel:PORT, serial:PORT, sim"):
        open_adapter("can:0", ROBOT)
    with pytest.raises(ModelInputError, match="give the port"):
        open_adapter("serial", ROBOT)


@pytest.fixture
def device():
    dev = FakeDevice(4, names=ROBOT.tendon_names(), initial=[0.001, 0.0, -0.001, 0.0])
    dev.start()
    yield dev
    dev.close()


def test_serial_handshake_exchange_and_stop(device):
    adapter = SerialAdapter(device.path, ROBOT, timeout_s=0.2)
    first = adapter.connect()
    assert first.seq == -1 and np.allclose(first.actuators, [0.001, 0.0, -0.001, 0.0])
    assert adapter.names == ROBOT.tendon_names() and adapter.actuation == "displacement"
    for k in range(20):
        adapter.send(k, U * k / 20)
        fb = adapter.read()
        assert fb.seq == k and np.allclose(fb.actuators, U * k / 20)
    adapter.stop(U)
    deadline = time.monotonic() + 2
    while device.held is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert np.allclose(device.held, U)
    adapter.close()


def test_serial_device_that_stops_answering(device):
    device.silent_after = 5
    adapter = SerialAdapter(device.path, ROBOT, timeout_s=0.05)
    adapter.connect()
    for k in range(5):
        adapter.send(k, U)
        adapter.read()
    adapter.send(5, U)
    with pytest.raises(AdapterFault, match="no FB for SET 5 within 50 ms"):
        adapter.read()
    adapter.close()


def test_serial_device_fault_and_garbage_are_faults(device):
    device.fault_after = 1
    adapter = SerialAdapter(device.path, ROBOT, timeout_s=0.2)
    adapter.connect()
    adapter.send(0, U)
    adapter.read()
    adapter.send(1, U)
    with pytest.raises(AdapterFault, match="overcurrent"):
        adapter.read()
    with pytest.raises(AdapterFault, match="4 finite values"):
        adapter.send(2, [np.nan, 0, 0, 0])
    adapter.close()
    device.handle = lambda line: "FB 0 1.0 2.0 zz 4.0" if line.startswith("GET") else FakeDevice.handle(device, line)
    other = SerialAdapter(device.path, ROBOT, timeout_s=0.2)
    with pytest.raises(AdapterFault, match="non-numeric"):
        other.connect()
    other.close()


def test_serial_refuses_a_device_for_another_robot():
    dev = FakeDevice(3, names=["a", "b", "c"])
    dev.start()
    try:
        with pytest.raises(AdapterFault, match="3 actuators, robot 'seed001-tdcr' has 4 tendons"):
            SerialAdapter(dev.path, ROBOT, timeout_s=0.2).connect()
    finally:
        dev.close()
    with pytest.raises(AdapterFault, match="cannot open"):
        SerialAdapter("/nonexistent/tty", ROBOT).connect()


def test_fake_device_runs_as_its_own_process(tmp_path):
    link = tmp_path / "tty"
    proc = subprocess.Popen([sys.executable, "-m", "robots.adapters.fake_device", "--n", "4", "--link", str(link),
                             "--names", ",".join(ROBOT.tendon_names())], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("READY ")
        adapter = SerialAdapter(str(link), ROBOT, timeout_s=0.5)
        adapter.connect()
        adapter.send(0, U)
        assert np.allclose(adapter.read().actuators, U)
        adapter.close()
    finally:
        proc.kill()
        proc.wait()
