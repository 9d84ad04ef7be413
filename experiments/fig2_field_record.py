"""Seed Fig. 2: torque on bit against bit speed, and bit speed in time, of the (reference) record."""

from seedfig_common import OUT, plt, reference, save


def main(out_dir=OUT, duration=None):
    record, *_ = reference(duration)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(record.bit_speed, record.bit_torque, ".", ms=1.5, color="0.3")
    ax[0].set(xlabel="bit speed (rad/s)", ylabel="torque on bit (N m)", title="torque against speed")
    ax[1].plot(record.time, record.bit_speed, lw=0.8)
    ax[1].set(xlabel="time (s)", ylabel="bit speed (rad/s)", title="bit speed (50 Hz)")
    return save(fig, out_dir, "fig2_field_record.png")


if __name__ == "__main__":
    main()
