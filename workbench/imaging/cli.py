"""Sub-commands ``workbench phantom ...`` (synthetic cohort and cine subject), ``workbench volume ...`` and
``workbench airway segment`` (the vocal-tract airway of a scan, its area function and resonances)."""

from __future__ import annotations

import argparse
import json
import time

from workbench.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("phantom", help="synthetic head-and-neck MRI cohort with tongue ground truth")
    sub = p.add_subparsers(dest="phantom_command", metavar="ACTION")
    p.set_defaults(func=lambda args: (p.print_help(), 1)[1])

    c = sub.add_parser("cohort", help="generate a cohort (half male, half female) into a folder")
    c.add_argument("--subjects", type=int, default=18, help="number of subjects (default 18)")
    c.add_argument("--out", required=True, help="output folder (replaced atomically if it holds a cohort)")
    c.add_argument("--seed", type=int, default=0, help="cohort seed (default 0)")
    c.add_argument("--workers", type=int, default=None, help="processes (default: CPU count)")
    c.add_argument("--spacing", type=float, default=None, help="voxel size in mm (default 0.94)")
    c.add_argument("--tissues", action="store_true", help="also write each subject's tissue map")
    c.add_argument("--hard", action="store_true",
                   help="the hard cohort: no shared frame (pose +-25 mm, +-15 deg), own fields of view, some single "
                        "anisotropic stacks (0.94 x 0.94 x 3 mm), some T1-like contrast")
    c.add_argument("--force", action="store_true",
                   help="replace --out even when it holds files the cohort did not write (they are lost)")
    c.set_defaults(func=_cmd_cohort)

    s = sub.add_parser("subject", help="generate one subject into a folder")
    s.add_argument("--id", default="M01", help="subject id, M.. (male) or F.. (female); default M01")
    s.add_argument("--seed", type=int, default=None,
                   help="subject seed (default: the seed this id gets in the cohort of --cohort-seed)")
    s.add_argument("--cohort-seed", type=int, default=0)
    s.add_argument("--out", required=True, help="output folder, written whole or not at all (an earlier "
                   "subject there is replaced once the new one is complete)")
    s.add_argument("--force", action="store_true", help="replace --out even when it holds other files")
    s.add_argument("--spacing", type=float, default=None, help="voxel size in mm (default 0.94)")
    s.add_argument("--tissues", action="store_true", help="also write the tissue map")
    s.add_argument("--stacks", action="store_true", help="also write the three simulated 3 mm stacks")
    s.set_defaults(func=_cmd_subject)

    f = sub.add_parser("figure", help="PNG of axial, coronal and sagittal slices with the tongue contour")
    f.add_argument("--cohort", required=True, help="cohort folder")
    f.add_argument("--subject", default="M01", help="subject id (default M01)")
    f.add_argument("--out", required=True, help="PNG path")
    f.add_argument("--point", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="world point (mm) the slices pass through (default: the tongue's centroid)")
    f.set_defaults(func=_cmd_figure)

    m = sub.add_parser("montage", help="PNG with one slice per subject of a cohort, tongue contour in red")
    m.add_argument("--cohort", required=True, help="cohort folder")
    m.add_argument("--out", required=True, help="PNG path")
    m.add_argument("--axis", default="sagittal", choices=["axial", "coronal", "sagittal"])
    m.set_defaults(func=_cmd_montage)

    v = subparsers.add_parser("volume", help="inspect volumes")
    vsub = v.add_subparsers(dest="volume_command", metavar="ACTION")
    v.set_defaults(func=lambda args: (v.print_help(), 1)[1])
    i = vsub.add_parser("info", help="shape, spacing, orientation, bounds and value range of a volume")
    i.add_argument("path", help="NIfTI / NRRD / MHA file or DICOM folder")
    i.add_argument("--series", default=None, help="DICOM series (index, UID or description)")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=_cmd_volume_info)
    r = vsub.add_parser("reconstruct", help="one isotropic volume from thick-slice stacks (super-resolution)")
    r.add_argument("stacks", nargs="+", help="the stacks (NIfTI / NRRD / MHA files or DICOM folders), e.g. SAG COR AX")
    r.add_argument("--out", required=True, help="output volume (.nii.gz)")
    r.add_argument("--spacing", type=float, default=None, help="output voxel size, mm [finest in-plane spacing]")
    r.add_argument("--iterations", type=int, default=5, help="back-projection iterations [5]")
    r.add_argument("--thickness", type=float, nargs="+", default=None,
                   help="slice thickness per stack, mm [each stack's slice spacing]")
    r.add_argument("--no-register", action="store_true", help="trust the stacks' headers (no rigid correction)")
    r.set_defaults(func=_cmd_volume_reconstruct)

    _register_airway(subparsers)

    ci = sub.add_parser("cine", help="dynamic subject: 26 cine frames (0.9 s) of tongue and jaw moved by a forward "
                        "FE simulation of a known activation pattern, with per-frame truth")
    ci.add_argument("--out", required=True, help="output folder (written whole or not at all)")
    ci.add_argument("--seed", type=int, default=0, help="noise seed (default 0); the motion does not depend on it")
    ci.add_argument("--force", action="store_true", help="replace --out even when it holds other files")
    ci.add_argument("--no-tags", action="store_true",
                    help="no tagged stacks (by default three per frame: tags normal to x, y and z)")
    ci.set_defaults(func=_cmd_cine)


def _cmd_cine(args: argparse.Namespace) -> int:
    from workbench.imaging.phantom.cine_writer import write_cine
    from workbench.progress import ProgressBar

    t0 = time.perf_counter()
    bar = ProgressBar()
    index = write_cine(args.out, seed=args.seed, force=args.force, tags=not args.no_tags,
                       progress=lambda f, what: bar(f, what))
    bar.done()
    s = index["seconds"]
    st = index["stack"]
    print(f"wrote {index['n_frames']} cine frames ({index['times_s'][-1]:.2f} s, one sagittal stack each: "
          f"{st['inplane_mm']} mm in-plane, {st['slice_thickness_mm']} mm slices) and their truth to {args.out}")
    if index.get("tagged"):
        print(f"tagged stacks per frame: {', '.join(index['tagged']['acquisitions'])} "
              f"({index['tagged']['spacing_mm']} mm tag period, T1 {index['tagged']['t1_s']} s)")
    print(f"simulation {s['simulation']:.1f} s, rendering {s['render_and_write']:.1f} s, tags {s['tags']:.1f} s, "
          f"fields {s['fields']:.1f} s; "
          f"total {time.perf_counter() - t0:.1f} s")
    return 0


def _point(text: str) -> list[float]:
    return [float(t) for t in text.replace(",", " ").split()]


def _register_airway(subparsers: argparse._SubParsersAction) -> None:
    a = subparsers.add_parser("airway", help="the vocal-tract airway of a scan: label, area function, resonances")
    asub = a.add_subparsers(dest="airway_command", metavar="ACTION")
    a.set_defaults(func=lambda args: (a.print_help(), 1)[1])
    g = asub.add_parser("segment", help="threshold-plus-connectivity airway between seeds, its centre line, "
                        "area function and resonances (Webster and 3D Helmholtz), with a PNG figure")
    g.add_argument("volume", help="CT or MRI volume (NIfTI / NRRD / MHA file or DICOM folder), air dark")
    g.add_argument("--out", required=True, help="output folder (written whole)")
    g.add_argument("--lips", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"),
                   help="world point (mm, RAS+) at the mouth end of the tract")
    g.add_argument("--glottis", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="world point (mm) at the glottis end [the lowest air behind the tongue]")
    g.add_argument("--via", type=float, nargs=3, action="append", default=None, metavar=("X", "Y", "Z"),
                   help="a point the tract passes (repeat, in order from the glottis), e.g. in the oropharynx")
    g.add_argument("--threshold", type=float, default=None,
                   help="air threshold in the image's units [half-way between air and soft tissue]")
    g.add_argument("--detour", type=float, default=12.0,
                   help="longest detour (mm) a tract voxel may add to the seeds' geodesic [12]")
    g.add_argument("--mesh-size", type=float, default=3.0, help="tetrahedron size for Helmholtz, mm [3]")
    g.add_argument("--series", default=None, help="DICOM series (index, UID or description)")
    g.add_argument("--force", action="store_true", help="replace --out even when it holds other files")
    g.set_defaults(func=_cmd_airway_segment)


AIRWAY_OUTPUTS = ("airway_label.nii.gz", "airway_surface.ply", "area_function.csv", "airway.json", "airway.png")


def _cmd_airway_segment(args: argparse.Namespace) -> int:
    import numpy as np

    from workbench.acoustics.area import save_area_csv
    from workbench.imaging.airway import label_surface, segment_tract
    from workbench.imaging.airway_acoustics import plot_tract, tract_acoustics
    from workbench.imaging.io import read_volume, write_surface, write_volume
    from workbench.outputs import atomic_write_text, output_folder

    if not (args.mesh_size > 0):
        raise InputError(f"must be a positive length in mm, got {args.mesh_size}", "--mesh-size")
    dest = output_folder(args.out, AIRWAY_OUTPUTS, force=args.force, command="airway segment")
    series: str | int | None = args.series
    if isinstance(series, str) and series.isdigit():
        series = int(series)
    t0 = time.perf_counter()
    image = read_volume(args.volume, series=series)
    seg = segment_tract(image, np.asarray(args.lips), None if args.glottis is None else np.asarray(args.glottis),
                        via=[np.asarray(p) for p in (args.via or [])], threshold=args.threshold,
                        detour_mm=args.detour)
    t1 = time.perf_counter()
    ac = tract_acoustics(seg, image, h=args.mesh_size * 1e-3)
    verts, faces = label_surface(seg.label, image, seg.threshold, path=seg.path)
    summary = {"format": "workbench-airway-ct", "version": 1, "volume": str(args.volume),
               "threshold": seg.threshold, "glottis_mm": seg.glottis.tolist(), "lips_mm": seg.lips.tolist(),
               "via_mm": [list(p) for p in (args.via or [])], "detour_mm": args.detour,
               "label_voxels": int(seg.label.data.sum()), "label_volume_mm3": seg.volume_mm3,
               "geodesic_length_mm": seg.length_mm, "segment_seconds": t1 - t0, **ac.as_dict()}
    with dest as folder:
        write_volume(seg.label, folder.file("airway_label.nii.gz"))
        write_surface(verts, faces, folder.file("airway_surface.ply"))
        save_area_csv(ac.area_function, folder.file("area_function.csv"))
        atomic_write_text(folder.file("airway.json"), json.dumps(summary, indent=1) + "\n")
        plot_tract(image, seg, ac, folder.file("airway.png"),
                   title=f"{args.volume}: airway by threshold ({seg.threshold:.0f}) + connectivity, "
                         f"detour <= {args.detour:g} mm")
        for name in AIRWAY_OUTPUTS:
            folder.written(name)
    h, w = ac.helmholtz["closed"], ac.webster["closed"]
    print(f"wrote {dest.out}: {summary['label_voxels']} voxels ({seg.volume_mm3 / 1e3:.1f} cm^3), centre line "
          f"{ac.length * 1e3:.0f} mm (pharynx {ac.pharynx_length * 1e3:.0f} mm)")
    print("resonances (Hz, glottis end closed):  " + "  ".join(f"R{k + 1} {a:.0f} / {b:.0f}"
                                                       for k, (a, b) in enumerate(zip(h, w, strict=True)))
          + "   (3D Helmholtz / Webster)")
    print(f"elapsed {time.perf_counter() - t0:.1f} s")
    return 0


def _cmd_volume_reconstruct(args: argparse.Namespace) -> int:
    from workbench.imaging.io import read_volume, write_volume
    from workbench.imaging.reconstruct import reconstruct_stacks
    from workbench.outputs import check_output_file
    from workbench.progress import ProgressBar

    out = check_output_file(args.out, "--out")
    stacks = [read_volume(p) for p in args.stacks]
    bar = ProgressBar()
    rec = reconstruct_stacks(stacks, spacing=args.spacing, iterations=args.iterations,
                             register=not args.no_register, thickness=args.thickness,
                             progress=lambda what, f: bar(f, what))
    bar.done()
    write_volume(rec.volume, out)
    v = rec.volume
    print(f"wrote {out}: {v.shape[0]} x {v.shape[1]} x {v.shape[2]} voxels of {v.affine[0, 0]:.3g} mm from "
          f"{len(stacks)} stacks, {len(rec.residual_rms)} iterations")
    for k, c in enumerate(rec.correction_summary()):
        print(f"  stack {k + 1} ({args.stacks[k]}): corrected by {c['translation_mm']:.2f} mm, {c['rotation_deg']:.2f} deg")
    if rec.residual_rms:
        print(f"  residual RMS {rec.residual_rms[0]:.3g} -> {rec.residual_rms[-1]:.3g} "
              f"(estimated noise {rec.noise:.3g})")
    return 0


def _options(args: argparse.Namespace) -> dict:
    return {} if args.spacing is None else {"spacing": args.spacing}


def _cmd_cohort(args: argparse.Namespace) -> int:
    from workbench.imaging.phantom import load_cohort, write_cohort

    t0 = time.perf_counter()
    cpu0 = _cpu_seconds()
    out = write_cohort(args.out, args.subjects, seed=args.seed, workers=args.workers, tissues=args.tissues,
                       hard=args.hard, force=args.force, **_options(args))
    elapsed = time.perf_counter() - t0
    cpu = _cpu_seconds() - cpu0
    n = len(load_cohort(out))
    print(f"wrote {n} subjects to {out}")
    print(f"elapsed {elapsed:.1f} s ({elapsed / n:.2f} s per subject); CPU time {cpu:.1f} s "
          f"({cpu / n:.2f} s per subject)")
    return 0


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished children (the worker processes)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _cmd_subject(args: argparse.Namespace) -> int:
    from workbench.imaging.phantom import generate_subject
    from workbench.imaging.phantom.cohort import save_volume, subject_seed, write_subject
    from workbench.outputs import output_folder

    sid = args.id
    if not sid or sid[0] not in "MF" or not sid[1:].isdigit():
        raise InputError(f"subject id must be M or F followed by digits (e.g. M01), got {sid!r}", "--id")
    group = "male" if sid[0] == "M" else "female"
    seed = subject_seed(args.cohort_seed, sid) if args.seed is None else args.seed
    names = ["image.nii.gz", "labels.nii.gz", "tongue.ply", "subject.json"]
    if args.tissues:
        names.append("tissues.nii.gz")
    dest = output_folder(args.out, names, force=args.force, command="phantom subject")
    out = dest.out
    t0 = time.perf_counter()
    subject = generate_subject(sid, group, seed, **_options(args))
    with dest as folder:
        assert folder.path is not None
        write_subject(subject, folder.path, tissues=args.tissues)
        if args.stacks:
            for st in subject.stacks:
                name = f"stack_{st.metadata['orientation']}.nii.gz"
                folder.expect(name)
                save_volume(st, folder.file(name))
                folder.written(name)
    print(f"wrote subject {sid} ({group}, seed {seed}) to {out} in {time.perf_counter() - t0:.1f} s")
    return 0


def _cmd_figure(args: argparse.Namespace) -> int:
    from workbench.imaging.phantom.cohort import cohort_entry, read_nifti
    from workbench.imaging.phantom.figure import save_subject_figure
    from workbench.outputs import check_output_file

    check_output_file(args.out, "PNG file")
    entry = cohort_entry(args.cohort, args.subject)
    image = read_nifti(entry.image)
    from workbench.imaging.io import read_surface

    verts, faces = read_surface(entry.surface)
    desc = entry.load_description()
    title = (f"synthetic subject {entry.id} ({entry.group}): T2-like isotropic reconstruction from three "
             f"3 mm stacks; red = ground-truth tongue surface")
    out = save_subject_figure(image, verts, faces, args.out, args.point, title=title)
    print(f"wrote {out} (subject {entry.id}, seed {desc.get('seed')})")
    return 0


def _cmd_montage(args: argparse.Namespace) -> int:
    from workbench.imaging.phantom import load_cohort
    from workbench.imaging.phantom.figure import save_cohort_montage
    from workbench.outputs import check_output_file

    check_output_file(args.out, "PNG file")
    entries = load_cohort(args.cohort)
    out = save_cohort_montage(entries, args.out, axis=args.axis)
    print(f"wrote {out} ({len(entries)} subjects)")
    return 0


def _cmd_volume_info(args: argparse.Namespace) -> int:
    from workbench.imaging.io import volume_info

    series: str | int | None = args.series
    if isinstance(series, str) and series.isdigit():
        series = int(series)
    info = volume_info(args.path, series=series)
    if args.json:
        print(json.dumps(info, indent=1, default=str))
        return 0
    for key, value in info.items():
        if key == "metadata" and isinstance(value, dict):
            for mk, mv in value.items():
                print(f"  {mk}: {mv}")
            continue
        print(f"{key}: {value}")
    return 0
