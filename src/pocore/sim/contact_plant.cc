// The closed loop's period in compiled code: the gateware (a CXXRTL library) and the contact
// plant of pocore.plant.contact.ContactPlant, for many loop periods in one call from Python.
//
// pocore.sim.compiled_plant prepends the declarations of `Params`, `State`, the field numbers
// `F_*` (generated from its ctypes structures, their one source) and `MAX_AXES` (the register
// map's) and compiles this file into a library of its own. Every expression below is written as
// the Python reference writes it, operation for operation and in the same order, so that the
// doubles come out bit for bit the same: HapticLoop.step, HapticLoop._voltage,
// ContactPlant.step, ContactScenario.intended, HallSensor.track and output, and
// pocore.plant.motor.adc_code. Build with -ffp-contract=off, so that the compiler does not fuse a
// multiply and an add that Python rounds twice. Several axes share the gateware's cycles; each
// has a plant of its own, stepped in the order in which HapticLoop steps them.

#include <chrono>
#include <cmath>
#include <cstdint>

typedef uint64_t (*Cycles)(void *handle, uint32_t *clk, uint64_t cycles);

namespace {

uint64_t get_bits(const uint32_t *words, int64_t offset, int64_t width) {
    uint64_t value = 0;
    for (int64_t k = 0; k < width; k++) {
        int64_t bit = offset + k;
        value |= static_cast<uint64_t>((words[bit >> 5] >> (bit & 31)) & 1u) << k;
    }
    return value;
}

void set_bits(uint32_t *words, int64_t offset, int64_t width, uint64_t value) {
    for (int64_t k = 0; k < width; k++) {
        int64_t bit = offset + k;
        uint32_t mask = 1u << (bit & 31);
        if ((value >> k) & 1)
            words[bit >> 5] |= mask;
        else
            words[bit >> 5] &= ~mask;
    }
}

// A field of the harness's packed inputs or outputs: offset, width and signedness.
int64_t get_field(const Params *p, const uint32_t *words, int field) {
    const int64_t *f = &p->fields[3 * field];
    uint64_t raw = get_bits(words, f[0], f[1]);
    if (f[2] && (raw >> (f[1] - 1)) & 1)
        return static_cast<int64_t>(raw) - (static_cast<int64_t>(1) << f[1]);
    return static_cast<int64_t>(raw);
}

void set_field(const Params *p, uint32_t *words, int field, int64_t value) {
    const int64_t *f = &p->fields[3 * field];
    set_bits(words, f[0], f[1], static_cast<uint64_t>(value));
}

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

// One axis of the loop: its plant, and the harness's packed words of its ports.
struct Axis {
    const Params *p;
    State *s;
    uint32_t *inputs;            // the harness's `inputs`, the words that the next cycle takes
    const uint32_t *outputs;     // the harness's `outputs`, as the last cycle left them
    int64_t on[4];               // each switch's on-cycles in the last part
};

struct Loop {
    Axis *axes;
    int64_t count;
    Cycles cycles;
    void *handle;
    uint32_t *clk;
};

// HapticLoop._run_part: run `cycles` cycles of the gateware, every axis's inputs set before;
// each axis's switches' on-cycles in them into its `on`.
void run_part(Loop &loop, int64_t cycles) {
    for (int64_t a = 0; a < loop.count; a++) {
        Axis &axis = loop.axes[a];
        set_field(axis.p, axis.inputs, F_adc_code, axis.s->adc_code);
        set_field(axis.p, axis.inputs, F_enc_target, axis.s->enc_target);
        set_field(axis.p, axis.inputs, F_enc_delay, axis.s->enc_delay);
    }
    // Timed for the benchmarks (State.gateware_s): the rest of the loop is the plant's.
    auto start = std::chrono::steady_clock::now();
    loop.cycles(loop.handle, loop.clk, static_cast<uint64_t>(cycles));
    loop.axes[0].s->gateware_s +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    for (int64_t a = 0; a < loop.count; a++) {
        Axis &axis = loop.axes[a];
        for (int k = 0; k < 4; k++) {
            int64_t total = get_field(axis.p, axis.outputs, F_on_cycles_0 + k);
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

// One ContactPlant.step, for the tests that compare it with Python's.
void pocore_plant_step(const Params *p, State *s, double t, double voltage, int stop_at_zero,
                       double dt) {
    plant_step(p, s, t, voltage, stop_at_zero != 0, dt);
}

// Run up to `periods` loop periods of `axes` axes, as HapticLoop.step runs them after the first:
// the gateware to the cycle in which the ADCs convert, the plants to there, the sensors
// sampled, the rest of the period, the encoders' next targets and delays. `p`, `s`, `inputs` and
// `outputs` hold an entry an axis, its Params, its State and its ports' words; the axes share
// the gateware, the period and its split, which axis 0's Params give. Stop early after a period
// in which the SPI master's `served` counter (axis 0's outputs) reads `served` (when `served` >=
// 0). `noise` holds one sensor noise sample per period, in volts, `periods` of them an axis, axis
// by axis. Every `record_every`-th period appends a row of RECORDED values an axis to `records`,
// axis 0's first (the PO, PC, iref and damping as the probe's raw integers), and counts the
// period in `*rows`. Return the periods run, or BAD_AXES, having run nothing, if `axes` is not
// 1 to MAX_AXES.
uint64_t pocore_contact_run(const Params *p, State *s, int64_t axes, Cycles cycles,
                            void *handle, uint32_t *clk, uint32_t *const *inputs,
                            const uint32_t *const *outputs, const double *noise,
                            uint64_t periods, int64_t served, double *records, uint64_t *rows) {
    Axis each[MAX_AXES];
    if (axes < 1 || axes > MAX_AXES)
        return BAD_AXES;
    for (int64_t a = 0; a < axes; a++)
        each[a] = Axis{&p[a], &s[a], inputs[a], outputs[a], {0, 0, 0, 0}};
    Loop loop = {each, axes, cycles, handle, clk};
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
                row[4] = static_cast<double>(get_field(ap, outputs[a], F_probe_po));
                row[5] = static_cast<double>(get_field(ap, outputs[a], F_probe_pc));
                row[6] = static_cast<double>(get_field(ap, outputs[a], F_probe_iref));
                row[7] = as->current;
                row[8] = static_cast<double>(get_field(ap, outputs[a], F_probe_damping));
            }
        }
        if (record)
            *rows += 1;
        if (served >= 0 && get_field(p, outputs[0], F_spi_served) == served)
            break;
    }
    return n;
}

}  // extern "C"
