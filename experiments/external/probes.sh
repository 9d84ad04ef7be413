#!/bin/bash
# Reproductions of the stickslip behaviours reported from the external check (run from this folder).
S=../../.venv/bin/stickslip
set -x
# D3: more modes in the project's model: the peak torque on w2km doubles (10 -> 20 modes), and at
#     30 modes the stick-phase torque is not converged in dt (0.512 ms vs 0.128 ms)
for c in w2km_truth_modes10 w2km_truth_modes20 w2km_truth_modes30 w2km_truth_modes30_dt128; do
  $S simulate probes/$c.toml --out /tmp/probe_$c.nc
done
../../.venv/bin/python - <<'PY'
import xarray as xr
for c in ["w2km_truth_modes10", "w2km_truth_modes20", "w2km_truth_modes30", "w2km_truth_modes30_dt128"]:
    ds = xr.open_dataset(f"/tmp/probe_{c}.nc").sel(time=slice(30, None))
    T = ds.bit_torque.values.ravel()
    print(f"{c}: bit torque max {T.max():.0f}, min {T.min():.0f} N m")
PY
# D1: a report on a window shorter than the campaign's realizations, no warning
$S report --campaign runs/w3km_s1/P.zarr --record runs/w3km_s1/B.csv --end 80 --out /tmp/probe_short
# D2: glitch detector flags the breakaway/arrest torque peaks of a clean record as spikes
$S identify runs/w3km_s1/A.csv --law hysteretic --json /tmp/probe_id.json
python3 -c "import json; print(json.load(open('/tmp/probe_id.json'))['glitches'])"
# D6: a record of another well / top speed against a campaign: no warning, only verdicts
$S report --campaign runs/w3km_s1/P.zarr --record runs/w2km_s1/B.csv --out /tmp/probe_wrongwell
