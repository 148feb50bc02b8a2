"""Loads an exported body in MuJoCo (MJCF) and yourdfpy (URDF) and prints what they make of it.

Used by tests/tests/export.rs, which compares the figures with the worker's own (positions at
neutral pose, masses, the height after the settle). This script fails by itself, with a message,
on what needs no comparison: a warning from MuJoCo, an initial penetration, a URDF that does not
validate, a non-finite state.

    python check.py --mjcf BODY.xml --urdf BODY.urdf --settle-steps 100
"""

import argparse
import json
import sys

import mujoco
import numpy as np
import yourdfpy

PENETRATION_TOLERANCE = 1e-9


def warnings(data):
    """MuJoCo's warning counters that are not zero, by name."""
    counts = {}
    for k in range(len(data.warning)):
        if data.warning[k].number:
            counts[mujoco.mjtWarning(k).name] = int(data.warning[k].number)
    return counts


def body_positions(model, data, suffix):
    return {
        model.body(b).name: data.xpos[b].tolist()
        for b in range(model.nbody)
        if model.body(b).name.endswith(suffix)
    }


def check_mjcf(path, settle_steps):
    model = mujoco.MjModel.from_xml_path(path)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    if warnings(data):
        sys.exit(f"{path}: MuJoCo warns at load: {warnings(data)}")
    dists = [data.contact[k].dist for k in range(data.ncon)]
    if dists and min(dists) < -PENETRATION_TOLERANCE:
        worst = int(np.argmin(dists))
        c = data.contact[worst]
        sys.exit(
            f"{path}: initial penetration {-dists[worst]:.3g} between "
            f"{model.geom(c.geom1).name} and {model.geom(c.geom2).name}"
        )
    report = {
        "bodies": int(model.nbody - 1),
        "joints": int(model.njnt),
        "actuators": [model.actuator(a).name for a in range(model.nu)],
        "mass": float(model.body_subtreemass[0]),
        "contacts_at_start": int(data.ncon),
        "distal": body_positions(model, data, "_distal"),
        "timestep": float(model.opt.timestep),
    }
    # The settle: every target 0, as the worker holds it for the first 2 s.
    data.ctrl[:] = 0.0
    for _ in range(settle_steps):
        mujoco.mj_step(model, data)
    if not np.all(np.isfinite(data.qpos)):
        sys.exit(f"{path}: the state is not finite after the settle")
    if warnings(data):
        sys.exit(f"{path}: MuJoCo warns during the settle: {warnings(data)}")
    report["settled"] = body_positions(model, data, "_distal")
    report["settled_lowest"] = lowest_point(model, data)
    report["settled_speed"] = float(np.abs(data.qvel).max())
    return report


def lowest_point(model, data):
    """The lowest corner of any box (the floor aside), in world y."""
    lowest = np.inf
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
            continue
        rot = data.geom_xmat[g].reshape(3, 3)
        reach = np.abs(rot[1]) @ model.geom_size[g]
        lowest = min(lowest, data.geom_xpos[g][1] - reach)
    return float(lowest)


def check_urdf(path):
    robot = yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=False)
    if not robot.validate():
        sys.exit(f"{path}: yourdfpy finds the URDF invalid")
    links = robot.robot.links
    report = {
        "links": len(links),
        "joints": {
            kind: sum(1 for j in robot.robot.joints if j.type == kind)
            for kind in ("revolute", "fixed")
        },
        "mass": float(sum(l.inertial.mass for l in links if l.inertial is not None)),
        "distal": {
            l.name: robot.get_transform(frame_to=l.name, frame_from="base")[:3, 3].tolist()
            for l in links
            if l.name.endswith("_distal")
        },
    }
    return report


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mjcf", required=True)
    ap.add_argument("--urdf", required=True)
    ap.add_argument("--settle-steps", type=int, required=True)
    args = ap.parse_args()
    out = {"mjcf": check_mjcf(args.mjcf, args.settle_steps), "urdf": check_urdf(args.urdf)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
