// The closed loop's period in compiled code: the gateware (a CXXRTL library), the emulators of
// the parts at its pins, and the contact plant of pocore.plant.contact.ContactPlant, for many
// loop periods in one call from Python.
//
// pocore.sim.compiled_plant prepends the declarations of `Params`, `State`, `Ports`,
// `HostPorts`, `AxisEmulators`, `HostEmulator` and `Gateware`, the field numbers `F_*`
// (generated from its ctypes structures, their one source), `MAX_AXES` (the register map's) and
// the emulators' timing constants (pocore.sim.emulators's), and compiles this file into a
// library of its own. Every expression of the plant below is written as the Python reference
// writes it, operation for operation and in the same order, so that the doubles come out bit for
// bit the same: HapticLoop.step, HapticLoop._voltage, ContactPlant.step,
// ContactScenario.intended, HallSensor.track and output, and pocore.plant.motor.adc_code. Build
// with -ffp-contract=off, so that the compiler does not fuse a multiply and an add that Python
// rounds twice. Several axes share the gateware's cycles; each has a plant of its own, stepped in
// the order in which HapticLoop steps them.
//
// The emulators are those of pocore.sim.emulators and pocore.sim.harness.HapticHarness, cycle
// for cycle: the ADC's serial interface, the encoder, the host's SPI master, the bridge monitor
// and the pin faults. Each cycle they drive the core's inputs from their state and the core's
// registers, the core steps one edge, and they take their next state from what it output in the
// cycle just clocked.

#include <chrono>
#include <cmath>
#include <cstdint>

typedef void (*Edge)(void *context, uint32_t *clk, int level);
typedef void (*Sample)(void *vcd, uint64_t time);

namespace {

uint64_t get_bits(const uint32_t *words, int64_t offset, int64_t width) {
    uint64_t value = 0;
    for (int64_t k = 0; k < width; k++) {
        int64_t bit = offset + k;
        value |= static_cast<uint64_t>((words[bit >> 5] >> (bit & 31)) & 1u) << k;
    }
    return value;
}

// A field of the probe's words: offset, width and signedness.
int64_t get_field(const Params *p, const uint32_t *words, int field) {
    const int64_t *f = &p->fields[3 * field];
    uint64_t raw = get_bits(words, f[0], f[1]);
    if (f[2] && (raw >> (f[1] - 1)) & 1)
        return static_cast<int64_t>(raw) - (static_cast<int64_t>(1) << f[1]);
    return static_cast<int64_t>(raw);
}

// --- The emulators at the core's pins, one cycle ------------------------------------------------

inline uint32_t level(const uint32_t *word) { return word[0] & 1u; }

// ADCEmulator's register after this cycle's edge, which SDO shows at once: CS falling loads the
// code, SCLK falling under CS shifts, CS rising clears.
inline int64_t adc_following(int64_t shift, int64_t code, int64_t previous_cs,
                             int64_t previous_sclk, uint32_t cs, uint32_t sclk) {
    if (previous_cs && !cs)
        return code & 0xFFF;
    if (!cs && previous_sclk && !sclk)
        return (shift << 1) & 0xFFFF;
    if (!previous_cs && cs)
        return 0;
    return shift;
}

bool tx_bit(const HostEmulator &h, int64_t bit) {
    return (h.tx[bit >> 5] >> (bit & 31)) & 1u;
}

// SPIMasterEmulator's next state, from its state and MISO now.
void host_cycle(HostEmulator &h, uint32_t miso) {
    enum { IDLE, LEAD, LOW, HIGH, TRAIL, GAP };
    bool done = h.timer == 0;
    int64_t timer = done ? 0 : h.timer - 1;
    switch (h.phase) {
    case IDLE:
        if (h.request != h.served && h.bits != 0) {
            h.index = h.width - 1;
            h.bits_left = h.bits;
            h.cs_n = 0;
            timer = SPI_HALF_PERIOD - 1;
            h.phase = LEAD;
        } else if (h.request != h.served) {
            h.served = h.request;
        }
        break;
    case LEAD:
        if (done) {
            h.mosi = tx_bit(h, h.width - 1);
            timer = SPI_HALF_PERIOD - 1;
            h.phase = LOW;
        }
        break;
    case LOW:
        if (done) {
            // rx <- (rx << 1) | miso, `width` bits.
            int64_t words = (h.width + 31) >> 5;
            for (int64_t k = words - 1; k > 0; k--)
                h.rx[k] = (h.rx[k] << 1) | (h.rx[k - 1] >> 31);
            h.rx[0] = (h.rx[0] << 1) | miso;
            if (h.width & 31)
                h.rx[words - 1] &= (1u << (h.width & 31)) - 1;
            h.sclk = 1;
            timer = SPI_HALF_PERIOD - 1;
            h.phase = HIGH;
        }
        break;
    case HIGH:
        if (done) {
            h.sclk = 0;
            timer = SPI_HALF_PERIOD - 1;
            if (h.bits_left == 1) {
                h.phase = TRAIL;
            } else {
                h.mosi = tx_bit(h, h.index - 1);
                h.index -= 1;
                h.phase = LOW;
            }
            h.bits_left -= 1;
        }
        break;
    case TRAIL:
        if (done) {
            h.cs_n = 1;
            timer = SPI_GAP - 1;
            h.phase = GAP;
        }
        break;
    default:                                        // GAP
        if (done) {
            h.served = h.request;
            h.phase = IDLE;
        }
        break;
    }
    h.timer = timer;
}

// What a cycle's drive found of one axis, for its emulators' next state: the core's CS and SCLK
// in the cycle, and the ADC emulators' registers after its edge.
struct Found {
    uint32_t cs, sclk;
    int64_t adc_shift, supply_shift;
};

// ADCEmulator's SDO and the encoder's lines, with the pin faults: one axis's inputs to the core
// in the present cycle, from the emulators' registers and the core's (its CS and SCLK are
// registers, which the edge before has committed; its output ports show them only after the
// next evaluation). Nothing changes but the inputs and `found`.
inline void axis_drive(const Ports &q, const AxisEmulators &e, Found &found) {
    uint32_t cs = level(q.adc_cs_register), sclk = level(q.adc_sclk_register);
    int64_t inject = e.inject;
    int64_t following = adc_following(e.adc_shift, e.adc_code, e.adc_previous_cs,
                                      e.adc_previous_sclk, cs, sclk);
    uint32_t sdo = static_cast<uint32_t>(following >> 15) & 1u;
    uint32_t high = (inject >> INJECT_ADC_SDO_HIGH) & 1, low = (inject >> INJECT_ADC_SDO_LOW) & 1;
    *q.adc_sdo = (sdo | high) & ~low & 1u;
    found = Found{cs, sclk, following, e.supply_shift};
    if (q.adc_sdo1) {
        found.supply_shift = adc_following(e.supply_shift, e.vbus_code, e.adc_previous_cs,
                                           e.adc_previous_sclk, cs, sclk);
        *q.adc_sdo1 = static_cast<uint32_t>(found.supply_shift >> 15) & 1u;
    }
    // Gray code: positions 0, 1, 2, 3 are (a, b) = (0, 0), (1, 0), (1, 1), (0, 1).
    int64_t position = e.enc_position;
    uint32_t a = static_cast<uint32_t>((position >> 1) ^ position) & 1u;
    uint32_t b = static_cast<uint32_t>(position >> 1) & 1u;
    uint32_t storm = static_cast<uint32_t>(e.storm) & 1u;
    uint32_t stuck = (inject >> INJECT_ENCODER_A_STUCK) & 1;
    uint32_t open = (inject >> INJECT_ENCODER_A_OPEN) & 1;
    *q.enc_a = ((a & ~stuck & 1u) ^ storm) | open;
    *q.enc_a_n = ((a ^ storm) ^ 1u) | open;
    *q.enc_b = b ^ storm;
    *q.enc_b_n = (b ^ storm) ^ 1u;
}

// One axis's emulators' next state, from what the cycle's drive found and the bridge's gates in
// the cycle (the core's output ports, after the edge's evaluation).
inline void axis_advance(const Ports &q, AxisEmulators &e, const Found &found) {
    int64_t inject = e.inject;
    e.supply_shift = found.supply_shift;
    e.adc_shift = found.adc_shift;
    e.adc_previous_cs = found.cs;
    e.adc_previous_sclk = found.sclk;

    int64_t position = e.enc_position, target = e.enc_target;
    if (target != e.enc_previous_target && position == e.enc_previous_target) {
        e.enc_wait = e.enc_delay & 0xFF;
    } else if (e.enc_wait != 0) {
        e.enc_wait -= 1;
    } else if (position != target) {
        e.enc_position = target > position ? position + 1 : position - 1;
        e.enc_wait = ENCODER_SPACING - 1;
    }
    e.enc_previous_target = target;
    if ((inject >> INJECT_ENCODER_STORM) & 1) {
        if (e.storm_timer == 15)
            e.storm ^= 1;
        e.storm_timer = (e.storm_timer + 1) & 15;
    } else {
        e.storm_timer = 0;
        e.storm = 0;
    }

    uint32_t gates[4] = {level(q.gate_ah), level(q.gate_al), level(q.gate_bh), level(q.gate_bl)};
    for (int k = 0; k < 4; k++)
        e.on_cycles[k] = (e.on_cycles[k] + gates[k]) & 0xFFFF;
    if (gates[0] | gates[1] | gates[2] | gates[3])
        e.off_cycles = 0;
    else if (e.off_cycles != 0xFFFF)
        e.off_cycles += 1;
    if ((gates[0] & gates[1]) | (gates[2] & gates[3]))
        e.shoot_through = 1;
}

// Every input of the core in the present cycle; what it found of each axis into `found`.
inline void drive(const Gateware &g, int64_t axes, Found *found) {
    const HostPorts &hp = *g.host_ports;
    const HostEmulator &h = *g.host;
    *hp.host_cs_n = static_cast<uint32_t>(h.cs_n);
    *hp.host_sclk = static_cast<uint32_t>(h.sclk);
    *hp.host_mosi = static_cast<uint32_t>(h.mosi);
    for (int64_t a = 0; a < axes; a++)
        axis_drive(g.ports[a], g.emulators[a], found[a]);
}

// The core's clock (pocore_edge): 1 a rising edge, 0 a falling one, 2 an evaluation without an
// edge, 3 a rising edge and the falling one after it.
inline void edge(const Gateware &g, int level) {
    reinterpret_cast<Edge>(g.edge)(g.context, g.clk, level);
}

// Settle the core's outputs on its registers and this cycle's inputs, as a HapticHarness's
// outputs are after a run: no edge, no register changes.
void settle(const Gateware &g, int64_t axes) {
    Found found[MAX_AXES];
    drive(g, axes, found);
    edge(g, 2);
}

// Where run_cycles records each cycle's inputs of the core of `recorded_of` for a replay
// (pocore_record_inputs), if anywhere (null when nothing records): room for `recording_room`
// more, `recorded_inputs` so far.
const Gateware *recorded_of = nullptr;
uint16_t *recording = nullptr;
uint64_t recording_room = 0, recorded_inputs = 0;

// Axis 0's inputs and the host's in the present cycle, as bits: the host's CS, SCLK and MOSI,
// the ADC's two data lines, and the encoder's A, A inverted, B and B inverted, from bit 0.
inline uint16_t inputs_of(const Gateware &g) {
    const HostPorts &hp = *g.host_ports;
    const Ports &q = g.ports[0];
    uint32_t sdo1 = q.adc_sdo1 ? level(q.adc_sdo1) : 0;
    return static_cast<uint16_t>(level(hp.host_cs_n) | level(hp.host_sclk) << 1
        | level(hp.host_mosi) << 2 | level(q.adc_sdo) << 3 | sdo1 << 4 | level(q.enc_a) << 5
        | level(q.enc_a_n) << 6 | level(q.enc_b) << 7 | level(q.enc_b_n) << 8);
}

inline void set_inputs(const Gateware &g, uint16_t bits) {
    const HostPorts &hp = *g.host_ports;
    const Ports &q = g.ports[0];
    *hp.host_cs_n = bits & 1u;
    *hp.host_sclk = (bits >> 1) & 1u;
    *hp.host_mosi = (bits >> 2) & 1u;
    *q.adc_sdo = (bits >> 3) & 1u;
    if (q.adc_sdo1)
        *q.adc_sdo1 = (bits >> 4) & 1u;
    *q.enc_a = (bits >> 5) & 1u;
    *q.enc_a_n = (bits >> 6) & 1u;
    *q.enc_b = (bits >> 7) & 1u;
    *q.enc_b_n = (bits >> 8) & 1u;
}

// Run `cycles` cycles of the gateware and its emulators, sampling the VCD if there is one (at
// the rising edge, and settled at the falling edge, as CxxrtlSimulation.run samples it). The
// falling edge changes no output port, so without a VCD the emulators take their next state
// after both edges. `Record` stores each cycle's inputs where `recording` points, while there is
// room: a template argument, so that the runs that do not record test nothing for it.
template <bool Record>
void run_cycles_of(const Gateware &g, int64_t axes, uint64_t cycles) {
    Found found[MAX_AXES];
    HostEmulator &h = *g.host;
    const uint32_t *miso = g.host_ports->host_miso;
    for (uint64_t n = 0; n < cycles; n++) {
        drive(g, axes, found);
        if (Record && recording_room != 0) {
            recording[recorded_inputs++] = inputs_of(g);
            recording_room -= 1;
        }
        if (g.vcd) {
            edge(g, 1);
            reinterpret_cast<Sample>(g.sample)(g.vcd, g.time + 2 * n * g.half);
        } else {
            edge(g, 3);
        }
        host_cycle(h, level(miso));
        for (int64_t a = 0; a < axes; a++)
            axis_advance(g.ports[a], g.emulators[a], found[a]);
        if (g.vcd) {
            edge(g, 0);
            settle(g, axes);
            reinterpret_cast<Sample>(g.sample)(g.vcd, g.time + (2 * n + 1) * g.half);
        }
    }
}

void run_cycles(const Gateware &g, int64_t axes, uint64_t cycles) {
    if (&g == recorded_of)
        run_cycles_of<true>(g, axes, cycles);
    else
        run_cycles_of<false>(g, axes, cycles);
}

// --- The plant ---------------------------------------------------------------------------------

// ContactScenario.intended: the hand's intended angle and rate at time t.
void intended(const Params *p, double t, double *angle, double *rate) {
    double start = p->wall_angle - 0.05;
    double target = p->wall_angle + p->press_depth;
    double t1 = p->approach_s + p->press_s;
    double t2 = t1 + p->hold_s;
    double t3 = t2 + p->withdraw_s;
    if (t < t1) {
        *rate = (target - start) / t1;
        *angle = start + *rate * t;
    } else if (t < t2) {
        *angle = target;
        *rate = 0.0;
    } else if (t < t3) {
        *rate = (start - target) / p->withdraw_s;
        *angle = target + *rate * (t - t2);
    } else {
        *angle = start;
        *rate = 0.0;
    }
}

// ContactPlant.step, with dt given.
void plant_step(const Params *p, State *s, double t, double voltage, bool stop_at_zero,
                double dt) {
    double decay = std::exp(-dt * p->resistance / p->inductance);
    double kt = p->kt, velocity = s->velocity;
    double before = s->current;
    double steady = (voltage - kt * velocity) / p->resistance;
    double current = steady + (before - steady) * decay;
    if (stop_at_zero && current * before < 0)
        current = 0.0;
    s->current = current;
    double mean_current = 0.5 * (before + current);
    // HallSensor.track
    double k = std::exp(-dt * 2 * M_PI * p->bandwidth_hz);
    s->hall_filtered = mean_current + (s->hall_filtered - mean_current) * k;

    double motor_torque = kt * mean_current;
    s->true_energy += -motor_torque * velocity * dt;
    double intended_angle, intended_rate;
    intended(p, t, &intended_angle, &intended_rate);
    double grasp = p->launch_velocity != 0.0 ? 0.0 :
        (p->grasp_stiffness * (s->hand_angle - s->angle)
         + p->grasp_damping * (s->hand_velocity - velocity));
    double muscle = (p->muscle_stiffness * (intended_angle - s->hand_angle)
                     + p->muscle_damping * (intended_rate - s->hand_velocity));
    s->hand_velocity += (muscle - grasp) / p->hand_inertia * dt;
    s->hand_angle += s->hand_velocity * dt;
    double drive = motor_torque + grasp;
    double new_velocity;
    if (velocity == 0.0 && std::fabs(drive) <= p->coulomb_friction) {
        new_velocity = 0.0;
    } else {
        double direction = std::copysign(1.0, velocity != 0.0 ? velocity : drive);
        double accel = (drive - p->viscous_damping * velocity
                        - p->coulomb_friction * direction) / p->inertia;
        new_velocity = velocity + accel * dt;
        if (new_velocity * direction < 0)
            new_velocity = 0.0;
    }
    s->velocity = new_velocity;
    s->angle += new_velocity * dt;
}

// HapticLoop._voltage: the mean winding voltage over `window` cycles from the on-cycles.
double winding_voltage(const Params *p, const State *s, const int64_t on[4], int64_t window) {
    int64_t a_high = on[0], a_low = on[1], b_high = on[2], b_low = on[3];
    double supply = p->supply, current = s->current;
    int direction = current > 0 ? 1 : current < 0 ? -1 :
        (a_high + b_low > a_low + b_high ? 1 : a_high + b_low < a_low + b_high ? -1 : 0);
    if (direction == 0)
        return p->kt * s->velocity;
    double a_off = direction > 0 ? -p->diode_drop : supply + p->diode_drop;
    double b_off = direction > 0 ? supply + p->diode_drop : -p->diode_drop;
    double v_a = static_cast<double>(a_high) * supply
        + static_cast<double>(window - a_high - a_low) * a_off;
    double v_b = static_cast<double>(b_high) * supply
        + static_cast<double>(window - b_high - b_low) * b_off;
    return (v_a - v_b) / static_cast<double>(window);
}

// One axis of the loop: its plant and its emulators.
struct Axis {
    const Params *p;
    State *s;
    AxisEmulators *e;
    const uint32_t *probe;       // the core's probe, as the last edge left it
    int64_t on[4];               // each switch's on-cycles in the last part
};

struct Loop {
    Axis *axes;
    int64_t count;
    const Gateware *gateware;
};

// HapticLoop._run_part: run `cycles` cycles of the gateware, every axis's inputs from its plant
// set before; each axis's switches' on-cycles in them into its `on`.
void run_part(Loop &loop, int64_t cycles) {
    for (int64_t a = 0; a < loop.count; a++) {
        Axis &axis = loop.axes[a];
        axis.e->adc_code = axis.s->adc_code;
        axis.e->enc_target = axis.s->enc_target;
        axis.e->enc_delay = axis.s->enc_delay;
    }
    // Timed for the benchmarks (State.gateware_s): the rest of the loop is the plant's.
    auto start = std::chrono::steady_clock::now();
    run_cycles(*loop.gateware, loop.count, static_cast<uint64_t>(cycles));
    loop.axes[0].s->gateware_s +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    for (int64_t a = 0; a < loop.count; a++) {
        Axis &axis = loop.axes[a];
        for (int k = 0; k < 4; k++) {
            int64_t total = axis.e->on_cycles[k];
            axis.on[k] = (total - axis.s->on_total[k]) & 0xFFFF;
            axis.s->on_total[k] = total;
        }
    }
}

// HapticLoop._plant_part: every axis's plant over the part just run.
void plant_part(Loop &loop, double t, int64_t cycles) {
    for (int64_t a = 0; a < loop.count; a++) {
        Axis &axis = loop.axes[a];
        const int64_t *on = axis.on;
        bool any = on[0] || on[1] || on[2] || on[3];
        plant_step(axis.p, axis.s, t, winding_voltage(axis.p, axis.s, on, cycles), !any,
                   static_cast<double>(cycles) / axis.p->clk_hz);
    }
}

// HallSensor.output and pocore.plant.motor.adc_code, with the noise drawn in Python.
void sense(const Params *p, State *s, double noise) {
    double voltage = p->vcc / 2 + p->sensitivity * s->hall_filtered + noise;
    double scaled = std::floor(voltage / p->adc_vref * static_cast<double>(1 << p->adc_bits));
    int64_t top = (static_cast<int64_t>(1) << p->adc_bits) - 1;
    int64_t code = scaled <= 0.0 ? 0 : scaled >= static_cast<double>(top) ? top :
        static_cast<int64_t>(scaled);
    s->adc_code = p->adc_override >= 0 ? p->adc_override : code;
}

int64_t count_of(const Params *p, double angle) {
    return static_cast<int64_t>(std::floor(angle / p->step_rad + 0.5));
}

}  // namespace

extern "C" {

// Record each cycle's inputs of the core of `g`, of one axis (inputs_of), into `buffer`, up to
// `room` of them, from now on; a null `buffer` ends `g`'s recording. One recording at a time: a
// new one ends the last, whosever it was. Return how many inputs `g`'s last recording holds (0
// if another core's recording ended it).
uint64_t pocore_record_inputs(const Gateware *g, uint16_t *buffer, uint64_t room) {
    if (!buffer && recorded_of != g)
        return 0;                         // another core records: leave it alone
    uint64_t held = recorded_of == g ? recorded_inputs : 0;
    recorded_of = buffer ? g : nullptr;
    recording = buffer;
    recording_room = buffer ? room : 0;
    recorded_inputs = 0;
    return held;
}

// Drive a core of one axis with `cycles` recorded inputs, one a cycle, and nothing else: no
// emulator, plant or host. The last inputs stay on its pins.
void pocore_replay_inputs(const Gateware *g, const uint16_t *inputs, uint64_t cycles) {
    for (uint64_t n = 0; n < cycles; n++) {
        set_inputs(*g, inputs[n]);
        edge(*g, 3);
    }
}

// One ContactPlant.step, for the tests that compare it with Python's.
void pocore_plant_step(const Params *p, State *s, double t, double voltage, int stop_at_zero,
                       double dt) {
    plant_step(p, s, t, voltage, stop_at_zero != 0, dt);
}

// Run `cycles` cycles of the gateware of `axes` axes and its emulators, as they are: the loop
// with its plants stepped in Python. Return `cycles`, or BAD_AXES, having run nothing, if `axes`
// is not 1 to MAX_AXES.
uint64_t pocore_gateware_run(const Gateware *g, int64_t axes, uint64_t cycles) {
    if (axes < 1 || axes > MAX_AXES)
        return BAD_AXES;
    run_cycles(*g, axes, cycles);
    settle(*g, axes);
    return cycles;
}

// Run up to `periods` loop periods of `axes` axes, as HapticLoop.step runs them after the first:
// the gateware to the cycle in which the ADCs convert, the plants to there, the sensors
// sampled, the rest of the period, the encoders' next targets and delays. `p` and `s` hold an
// entry an axis, its Params and its State, and `g` the gateware and its emulators; the axes
// share the gateware, the period and its split, which axis 0's Params give. Stop early after a
// period in which the SPI master's `served` counter reads `served` (when `served` >= 0). `noise`
// holds one sensor noise sample per period, in volts, `periods` of them an axis, axis by axis.
// Every `record_every`-th period appends a row of RECORDED values an axis to `records`, axis 0's
// first (the PO, PC, iref and damping as the probe's raw integers), and counts the period in
// `*rows`. Return the periods run, or BAD_AXES, having run nothing, if `axes` is not 1 to
// MAX_AXES.
uint64_t pocore_contact_run(const Params *p, State *s, int64_t axes, const Gateware *g,
                            const double *noise, uint64_t periods, int64_t served,
                            double *records, uint64_t *rows) {
    Axis each[MAX_AXES];
    if (axes < 1 || axes > MAX_AXES)
        return BAD_AXES;
    for (int64_t a = 0; a < axes; a++)
        each[a] = Axis{&p[a], &s[a], &g->emulators[a], g->ports[a].probe, {0, 0, 0, 0}};
    Loop loop = {each, axes, g};
    const int64_t window = p->window, split = p->split;
    double before[MAX_AXES];
    uint64_t n = 0;
    *rows = 0;
    while (n < periods) {
        double t = static_cast<double>(s->periods) * p->period_s;
        for (int64_t a = 0; a < axes; a++)
            before[a] = s[a].angle;
        if (split) {
            run_part(loop, split);
            plant_part(loop, t, split);
        }
        for (int64_t a = 0; a < axes; a++)
            sense(&p[a], &s[a], noise[static_cast<uint64_t>(a) * periods + n]);
        run_part(loop, window - split);
        plant_part(loop, t + static_cast<double>(split) / p->clk_hz, window - split);
        n += 1;
        bool record = (s->periods + 1) % p->record_every == 0;
        if (record)
            settle(*g, axes);             // the probe, as a HapticHarness shows it
        for (int64_t a = 0; a < axes; a++) {
            const Params *ap = &p[a];
            State *as = &s[a];
            as->periods += 1;
            int64_t count = count_of(ap, as->angle);
            int64_t delay = 0;
            if (count != as->count && as->angle != before[a]) {
                double towards = static_cast<double>(as->count) + (count > as->count ? 0.5 : -0.5);
                double fraction = (towards * ap->step_rad - before[a]) / (as->angle - before[a]);
                double cycle = fraction * static_cast<double>(window);
                delay = cycle >= static_cast<double>(window - 1) ? window - 1 :
                    cycle <= 0.0 ? 0 : static_cast<int64_t>(cycle);
            }
            as->count = count;
            as->enc_target = count - ap->home;
            as->enc_delay = delay;
            if (record) {
                double *row = records + 9 * (*rows * static_cast<uint64_t>(axes) + a);
                row[0] = t + ap->period_s;
                row[1] = as->angle;
                row[2] = as->velocity;
                row[3] = as->true_energy;
                row[4] = static_cast<double>(get_field(ap, each[a].probe, F_probe_po));
                row[5] = static_cast<double>(get_field(ap, each[a].probe, F_probe_pc));
                row[6] = static_cast<double>(get_field(ap, each[a].probe, F_probe_iref));
                row[7] = as->current;
                row[8] = static_cast<double>(get_field(ap, each[a].probe, F_probe_damping));
            }
        }
        if (record)
            *rows += 1;
        if (served >= 0 && g->host->served == served)
            break;
    }
    settle(*g, axes);                     // the outputs, as a HapticHarness shows them
    return n;
}

}  // extern "C"
