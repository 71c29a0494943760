# amaranth: UnusedElaboratable=no
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pocore.models import LowPassModel, PassivityModel
from pocore.po_pc import EnergySource, PassivityController, charged_source
from pocore.sim.testbench import run_simulation


def simulate(dut, events, *, n_cycles, source=EnergySource.MEAN, enable=1, pc_cap=(1 << 15) - 1,
             current_limit=(1 << 15) - 1, deadband=0, damping=0, resets=(), check=True):
    """Drive the block per cycle and compare it with the model in every cycle.

    ``events`` maps a cycle to a dict with any of ``step``/``dir`` (a step in that cycle),
    ``sampled`` (a sample of ``current`` in that cycle, for the low-pass), ``velocity``,
    ``current``, ``f2``, ``sum``/``count`` (held from then on); ``damping`` is
    the injected damping current, held throughout. Returns a list of
    per-edge records ``(dir, displacement, po, w, dissipated, f2)``, the overrun count and the
    PC in every cycle.
    """
    model = PassivityModel(dut).configure(source=source, enable=bool(enable), pc_cap=pc_cap,
                                          deadband=deadband)
    state = {"velocity": 0, "current": 0, "f2": 0, "sum": 0, "count": 0}
    low_pass = LowPassModel()
    queue, records, pcs = [], [], []
    overruns = {"gw": 0, "model": 0}
    last = {"dir": None}

    async def testbench(ctx):
        for port, value in ((dut.source, source), (dut.enable, enable), (dut.pc_cap, pc_cap),
                            (dut.current_limit, current_limit), (dut.deadband, deadband),
                            (dut.damping, damping)):
            ctx.set(port, value)
        stepped = None
        previous_velocity = 0                 # the block registers whether it was 0
        shown_magnitude = 0                   # the magnitude its `pc` shows: the state's before
        shown_base = 0                        # and the edge's magnitude it decays from
        # The block's iref, two cycles behind its f2 and PC: (iref, f2) now and in the next cycle.
        iref_pipeline = [(0, 0), (0, 0)]
        for cycle in range(n_cycles):
            event = events.get(cycle, {})
            for key in ("velocity", "current", "f2", "sum", "count"):
                if key in event:
                    state[key] = event[key]
            step = int("step" in event)
            ctx.set(dut.step, step)
            ctx.set(dut.dir, event.get("dir", 0))
            ctx.set(dut.po_reset, int(cycle in resets))
            ctx.set(dut.velocity, state["velocity"])
            ctx.set(dut.estimate.moving, state["velocity"] != 0)
            ctx.set(dut.current, state["current"])
            ctx.set(dut.f2, state["f2"])
            if dut.mean_source:
                ctx.set(dut.interval.sum, state["sum"])
                ctx.set(dut.interval.count, state["count"])
            sampled = int("sampled" in event)
            if dut.filtered_source:
                ctx.set(dut.sampled, sampled)
            # An edge's charge shows in the cycle that `updated` strobes; the block then takes the
            # waiting edge, so an edge captured in that same cycle still finds room.
            if ctx.get(dut.updated):
                job = queue.pop(0)
                continues = last["dir"] is not None and job["dir"] == last["dir"]
                last["dir"] = job["dir"]
                model.step(**job)
                records.append((job["dir"], (1 if job["dir"] == 0 else -1) if continues else 0,
                                ctx.get(dut.po), ctx.get(dut.w), ctx.get(dut.dissipated),
                                job["f2"]))
                if check:
                    assert (ctx.get(dut.po), ctx.get(dut.w), ctx.get(dut.dissipated)) == \
                        (model.po, model.w, model.dissipated)
            pc_model = model.pc(state["velocity"], previous_velocity, shown_magnitude)
            iref_model, iref_f2 = iref_pipeline[0]
            if stepped is not None:                       # the block captures this cycle
                # The low-pass shows the samples of the cycles before this one.
                job = {"dir": stepped, "current": state["current"], "iref": iref_model,
                       "f2": iref_f2, "sum": state["sum"], "count": state["count"],
                       "filtered": low_pass.output}
                if len(queue) == 2:
                    overruns["model"] += 1
                else:
                    queue.append(job)
            overruns["gw"] += ctx.get(dut.overrun)
            pc = ctx.get(dut.pc)
            pcs.append(pc)
            if check:
                assert pc == pc_model
                assert ctx.get(dut.iref) == iref_model
            iref_pipeline = [iref_pipeline[1],
                             (model.iref(state["f2"], pc_model, current_limit, damping),
                              state["f2"])]
            # The PC never pushes along the velocity estimate, and it decays no slower than
            # the estimate's standstill bound.
            assert pc * state["velocity"] <= 0
            if model.elapsed > model.period > 0:
                assert abs(pc) * model.elapsed <= shown_base * model.period
            shown_magnitude, shown_base = model.decayed(), model.pc_magnitude
            if cycle in resets:                 # the block's state shows it in the next cycle
                model.po_reset()
            model.tick(step)
            if sampled and dut.filtered_source:
                low_pass.sample(state["current"])
            previous_velocity = state["velocity"]
            stepped = event.get("dir", 0) if step else None
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert overruns["gw"] == overruns["model"]
    return records, overruns["gw"], pcs


edge_plans = st.lists(
    st.tuples(st.integers(3, 80),                  # cycles to the next edge
              st.integers(0, 1),                   # direction
              st.integers(-3000, 3000),            # measured current then
              st.integers(-2000, 2000),            # f2 then
              st.integers(0, 12),                  # samples in the interval
              st.sampled_from([-1, 0, 1])),        # velocity sign after the edge
    min_size=1, max_size=25)


def plan_events(plan):
    events, cycle = {}, 5

    def add(at, **values):
        events.setdefault(at, {}).update(values)

    for gap, direction, current, f2, count, sign in plan:
        cycle += gap
        add(cycle, step=1, dir=direction, current=current, f2=f2)
        mean = current if count else 0
        # A sample for the low-pass in the cycle that the edge is captured, which it does not
        # see yet, and one in the next.
        add(cycle + 1, sum=mean * count + (count // 2), count=count, sampled=1)
        add(cycle + 2, velocity=sign * (1000 + gap), sampled=1)
    return events, cycle + 200


@settings(max_examples=40, deadline=None)
@given(edge_plans, st.sampled_from(list(EnergySource)), st.booleans(),
       st.sampled_from([50, 2000, (1 << 15) - 1]), st.sampled_from([0, 40]), st.booleans(),
       st.sampled_from([0, 37, -900]), st.booleans())
# An edge captured in the very cycle an earlier edge's charge shows: the block has room for it.
# (This once failed in the test's own model of the queue, not in the block.)
@example(plan=[(3, 0, 0, 0, 0, -1), (4, 0, 0, 0, 1, -1), (7, 0, 0, 0, 0, -1),
               (15, 0, 0, 0, 0, -1)], source=EnergySource.MEAN, enable=False, pc_cap=50,
         deadband=0, mean_source=True, damping=0, filtered_source=False)
def test_matches_model(plan, source, enable, pc_cap, deadband, mean_source, damping,
                       filtered_source):
    # Without the mean source, MEAN charges the filtered current, or the reference current
    # without the low-pass, as FILTERED does then (the model follows the block's; the next
    # tests check them).
    dut = PassivityController(po_width=24, mean_source=mean_source,
                              filtered_source=filtered_source)
    events, n = plan_events(plan)
    simulate(dut, events, n_cycles=n, source=source, enable=int(enable), pc_cap=pc_cap,
             deadband=deadband, current_limit=2500, damping=damping)


def test_the_filtered_source_charges_the_low_pass_of_the_samples():
    # 400 samples of 1000 LSBs, one every 2 cycles, then three edges forward, the PC off: each
    # charges the low-pass's output, 1000 * (1 - (1 - 2**-8)**400) = 791 LSBs to within the
    # floors of the shift (the filter's accumulator loses at most one LSB a sample).
    events = {2 * k + 1: {"sampled": 1} for k in range(400)}
    events[0] = {"current": 1000}
    for k, cycle in enumerate((900, 940, 980)):
        events[cycle] = {"step": 1, "dir": 0}
    dut = PassivityController(po_width=24, filtered_source=True)
    records, _, _ = simulate(dut, events, n_cycles=1100, source=EnergySource.FILTERED, enable=0)
    po = [record[2] for record in records]
    expected = 1000 * (1 - (1 - 2 ** -8) ** 400)
    charged = po[1] - po[2]
    assert po[0] == 0 and po[1] == -charged and abs(charged - expected) <= 3
    assert po[2] - po[1] == po[1] - po[0]


def test_without_the_mean_source_mean_charges_the_reference():
    # Edges forward with f2 = 300 and a measured current of -40, the PC off (so iref is 300):
    # the energy charged is the reference's unless the source is EDGE.
    plan = [(40, 0, -40, 300, 5, 1)] * 4
    events, n = plan_events(plan)

    def energies(source):
        dut = PassivityController(po_width=24, mean_source=False)
        records, _, _ = simulate(dut, events, n_cycles=n, source=source, enable=0)
        return [po for _, _, po, _, _, _ in records]

    reference = energies(EnergySource.REFERENCE)
    assert energies(EnergySource.MEAN) == reference == [0, -300, -600, -900]
    assert energies(EnergySource.EDGE) == [0, 40, 80, 120]


@pytest.mark.parametrize("mean_source, filtered_source, charged", [
    # What EDGE, MEAN, REFERENCE and FILTERED charge, in that order.
    (True, True, "EDGE MEAN REFERENCE FILTERED"),
    (True, False, "EDGE MEAN REFERENCE REFERENCE"),
    (False, True, "EDGE FILTERED REFERENCE FILTERED"),
    (False, False, "EDGE REFERENCE REFERENCE REFERENCE"),
])
def test_charged_source_names_the_stand_ins(mean_source, filtered_source, charged):
    assert [charged_source(source, mean_source=mean_source, filtered_source=filtered_source).name
            for source in EnergySource] == charged.split()
    assert charged_source(1, mean_source=mean_source) is charged_source(EnergySource.MEAN,
                                                                          mean_source=mean_source)


def test_without_the_mean_source_mean_charges_the_filtered_current_if_there_is_one():
    # 200 samples of -40 LSBs, then edges forward with f2 = 300, the PC off: with the low-pass
    # the mean's stand-in is the filtered current, as FILTERED charges, not the reference.
    events = {2 * k + 1: {"sampled": 1} for k in range(200)}
    events[0] = {"current": -40, "f2": 300}
    for cycle in (500, 540, 580):
        events[cycle] = {"step": 1, "dir": 0}

    def energies(source):
        dut = PassivityController(po_width=24, mean_source=False, filtered_source=True)
        records, _, _ = simulate(dut, events, n_cycles=700, source=source, enable=0)
        return [po for _, _, po, _, _, _ in records]

    filtered = energies(EnergySource.FILTERED)
    assert energies(EnergySource.MEAN) == filtered
    assert filtered[0] == 0 and 0 < filtered[1] <= 40 and filtered[2] == 2 * filtered[1]
    assert energies(EnergySource.REFERENCE) == [0, -300, -600]


def test_reference_bookkeeping_is_exact():
    dut = PassivityController()
    plan = [(40, 0, 500, 300, 4, 1)] * 6 + [(40, 1, -800, -700, 4, -1)] * 6 + \
           [(60, 0, 100, 900, 3, 1)] * 5
    events, n = plan_events(plan)
    records, _, _ = simulate(dut, events, n_cycles=n, source=EnergySource.REFERENCE)
    previous_po = previous_dissipated = 0
    for _, displacement, po, _, dissipated, f2 in records:
        assert po - previous_po == -f2 * displacement + (dissipated - previous_dissipated)
        previous_po, previous_dissipated = po, dissipated
    assert any(d != 0 for _, d, *_ in records)


def test_reversal_charges_zero():
    plan = [(30, 0, 1000, 0, 3, 1), (30, 0, 1000, 0, 3, 1), (30, 1, 1000, 0, 3, 0),
            (30, 0, 1000, 0, 3, 0), (30, 1, 1000, 0, 3, 0)]
    events, n = plan_events(plan)
    for source in EnergySource:
        records, _, _ = simulate(PassivityController(), events, n_cycles=n, source=source)
        pos = [po for _, _, po, *_ in records]
        assert pos[0] == 0                           # the first edge after reset charges nothing
        # iref is 0 here, and the reference is what FILTERED charges without the low-pass.
        if source not in (EnergySource.REFERENCE, EnergySource.FILTERED):
            assert pos[1] == -1000                   # a count forward against +1000: energy out
        assert pos[2] == pos[3] == pos[4] == pos[1]  # every later edge reverses


def test_pc_opposes_motion_and_decays_at_standstill():
    dut = PassivityController()
    # Forward edges 40 cycles apart against a current pushing forward: the port gives energy
    # and the PC engages. Then the edges stop; the estimate reads 0 after 3000 cycles.
    events, last_edge = {}, None
    for k in range(6):
        last_edge = 10 + 40 * k
        events[last_edge] = {"step": 1, "dir": 0, "current": 2000, "f2": 0}
        events[last_edge + 1] = {"sum": 2000 * 3, "count": 3}
        events[last_edge + 2] = {"velocity": 5000}
    events[last_edge + 3000] = {"velocity": 0}
    records, _, pcs = simulate(dut, events, n_cycles=last_edge + 3100)
    magnitude = min(-records[-1][3], (1 << 15) - 1)
    assert magnitude > 0                                  # w < 0: the PC engaged
    assert pcs[last_edge + 30] == -magnitude              # full force, against the motion
    # Halved at each doubling past the 40-cycle period (visible a cycle after the threshold).
    assert pcs[last_edge + 40] == -magnitude
    assert pcs[last_edge + 41] == -(magnitude >> 1)
    assert pcs[last_edge + 320] == -(magnitude >> 3)
    assert pcs[last_edge + 321] == -(magnitude >> 4)
    assert pcs[last_edge + 3001] == 0 and pcs[-1] == 0


def test_saturation_never_wraps():
    dut = PassivityController(po_width=18)
    limit = -(1 << 17)
    plan = [(30, 0, 30000, 0, 0, 1)] * 12
    events, n = plan_events(plan)
    records, _, _ = simulate(dut, events, n_cycles=n, source=EnergySource.EDGE, current_limit=1000)
    pos = [po for _, _, po, *_ in records]
    assert pos[-1] == limit and all(b <= a for a, b in zip(pos, pos[1:]))


def test_iref_is_clamped():
    dut = PassivityController()
    plan = [(30, 0, 3000, 2000, 2, 1)] * 8
    events, n = plan_events(plan)
    simulate(dut, events, n_cycles=n, current_limit=1500, source=EnergySource.EDGE)


def test_po_reset():
    dut = PassivityController()
    plan = [(30, 0, 1500, 0, 2, 1)] * 6
    events, n = plan_events(plan)
    records, _, _ = simulate(dut, events, n_cycles=n + 50, resets={n + 10},
                          source=EnergySource.EDGE, check=False)
    assert records[-1][2] < 0

    values = []

    async def testbench(ctx):
        ctx.set(dut.po_reset, 1)
        await ctx.tick()
        ctx.set(dut.po_reset, 0)
        values.append((ctx.get(dut.po), ctx.get(dut.w), ctx.get(dut.dissipated),
                       ctx.get(dut.pc)))

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert values == [(0, 0, 0, 0)]


def test_overrun_when_edges_come_too_fast():
    dut = PassivityController()
    events = {}
    for k in range(6):
        events[10 + 2 * k] = {"step": 1, "dir": 0, "current": 100}
        events[11 + 2 * k] = {"sum": 100 * 3, "count": 3}
    _, overruns, _ = simulate(dut, events, n_cycles=200)
    assert overruns == 4            # one in work, one waiting, four dropped


def test_scales():
    dut = PassivityController()
    assert dut.energy_lsb == pytest.approx(23.5e-3 * 3.3 / 4096 / 0.185 * 2 * 3.141592653589793
                                           / 4096)
    assert dut.latency <= 43         # keeps up with a TMethodVelocity at 24 MHz (43 cycles)
    assert dut.current_lsb == pytest.approx(3.3 / 4096 / 0.185)


@pytest.mark.parametrize("kwargs, error, message", [
    ({"po_width": 8}, ValueError, r"^PO width must be at least 18, not 8$"),
    ({"po_width": "40"}, TypeError, r"^PO width must be an integer, not '40'$"),
    ({"velocity_width": 1}, ValueError, r"^Velocity width must be at least 2, not 1$"),
    ({"timer_width": 64}, ValueError, r"^Timer width must be at most 48, not 64$"),
    ({"kt": 0}, ValueError, r"^Torque constant must be positive, not 0\.0$"),
    ({"current_lsb": -1}, ValueError, r"^Current LSB must be positive, not -1\.0$"),
    ({"counts_per_rev": 0}, ValueError, r"^Counts per revolution must be at least 1, not 0$"),
    ({"mean_source": 1}, TypeError, r"^Mean source must be a bool, not 1$"),
])
def test_validation(kwargs, error, message):
    with pytest.raises(error, match=message):
        PassivityController(**kwargs)


# --- Float model and the software baseline -----------------------------------------------------

def test_float_model_agrees_with_the_integer_model():
    from pocore.models import FloatPassivityModel
    dut = PassivityController()
    lsb = 3.3 / 4096 / 0.185
    exact = PassivityModel(dut).configure(source=EnergySource.EDGE)
    floating = FloatPassivityModel(kt=23.5e-3, counts_per_rev=4096)
    for k, (direction, current) in enumerate([(0, 300), (0, 320), (0, 340), (1, 200), (1, 150),
                                              (1, -80), (0, 90), (0, 400), (0, 410)]):
        exact.step(dir=direction, current=current, iref=0, f2=0, sum=0, count=0)
        floating.step(direction, current * lsb)
        assert floating.po == pytest.approx(exact.po * dut.energy_lsb, rel=1e-9, abs=1e-15)
        assert floating.pc_magnitude == pytest.approx(exact.pc_magnitude * lsb, rel=1e-9)


def test_software_pc_removes_the_observed_deficit():
    from pocore.host import SoftwarePassivityController
    pc = SoftwarePassivityController(period_s=1e-3, counts_per_rev=4096)
    step = 2 * 3.141592653589793 / 4096
    # An environment that pushes along the motion generates energy: E goes negative.
    count, torques = 0, []
    pc.update(count, 0.01)
    for _ in range(3):
        count += 2
        torques.append(pc.update(count, 0.01))
    velocity = 2 * step / 1e-3
    assert pc.energy < 0 and pc.alpha == pytest.approx(-pc.energy / (1e-3 * velocity ** 2))
    assert torques[-1] == pytest.approx(-pc.alpha * velocity) and torques[-1] < 0
    # An environment that opposes the motion is passive: no PC.
    passive = SoftwarePassivityController()
    count = 0
    passive.update(count, 0.0)
    for _ in range(5):
        count += 1
        assert passive.update(count, -0.01) == 0.0
    assert passive.energy > 0


def test_contact_experiment_qualitative_results():
    # The paper's claims, on the benchmark's contact run: without PO/PC the contact generates
    # energy and buzzes; the gateware PO/PC holds it with far fewer PC sign flips than the
    # software PO/PC; the interval-mean observer is the most faithful. The withdrawal is half
    # the benchmark's and the rest a quarter: the software PO/PC chatters from the withdrawal's
    # start, so its sign flips still outnumber the gateware's many times over.
    import dataclasses

    from pocore.tools.bench.observer import SCENARIO, run_benchmark
    report = run_benchmark(dataclasses.replace(SCENARIO, withdraw_s=0.5, rest_s=0.05))
    off, software, gateware = (report["conditions"][name]
                               for name in ("off", "software", "gateware"))
    assert off["true_energy_end_mj"] < 0
    assert off["hold_position_pp_counts"] > 2 * gateware["hold_position_pp_counts"]
    assert gateware["pc_sign_flips"] * 10 <= software["pc_sign_flips"]
    assert gateware["hold_velocity_pp"] <= software["hold_velocity_pp"]
    ratios = {name: row["energy_ratio"] for name, row in report["sources"].items()}
    assert abs(ratios["mean"] - 1) < min(abs(ratios["edge"] - 1), abs(ratios["reference"] - 1))
    assert report["scenario"]["k_lim_n_m_per_rad"] == pytest.approx(2 * 1e-4 / 1e-3)


@pytest.mark.parametrize("mean_source", [True, False])
@pytest.mark.parametrize("source", list(EnergySource))
def test_latency_and_throughput(source, mean_source):
    dut = PassivityController(mean_source=mean_source)
    seen = []

    async def testbench(ctx):
        ctx.set(dut.source, source)
        for cycle in range(200):
            step = int(cycle % dut.latency == 5)
            ctx.set(dut.step, step)
            if mean_source:
                ctx.set(dut.interval.count, 3)
                ctx.set(dut.interval.sum, 300)
            if ctx.get(dut.updated):
                seen.append(cycle)
            assert not ctx.get(dut.overrun)
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    steps = [c for c in range(200) if c % dut.latency == 5]
    # Edges `latency` cycles apart are all charged, each at most `latency` cycles after its step.
    assert len(seen) >= len(steps) - 1
    assert all(0 < u - s <= dut.latency for s, u in zip(steps, seen))
    if source == EnergySource.MEAN or not mean_source:
        assert seen[0] - steps[0] == dut.latency
