"""`mi-face fit`: reconstruct a face from image(s)."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from ..fileio import output_folder, sigterm_interrupts
from .common import print_json, progress_printer
from .fit_options import add_fit_options, settings_from_args


def register(sub) -> None:
    f = sub.add_parser("fit", help="reconstruct a face from image(s) by analysis-by-synthesis")
    f.add_argument("images", nargs="+", help="PNG/JPEG (sRGB) or EXR (linear) images of one "
                   "person (with --each: images or folders, one or more people each); or one "
                   "video (mp4, mov, webm, mkv, avi) or folder of frames: one identity for "
                   "the clip, expression and pose per frame, blendshape CSV, glTF animation "
                   "and overlay video (pip install mi_face[video])")
    f.add_argument("--each", action="store_true", help="fit every image on its own, in one "
                   "process: OUT/NAME/ per image, summary.csv, contact_sheet.png")
    f.add_argument("--landmarks", nargs="+", help="one iBUG .pts, (68, 2) text or JSON file "
                   "per image (default: detect the faces, `pip install mi_face[detect]`)")
    f.add_argument("--face", type=int, help="without --landmarks: fit only detected face K "
                   "(0 = the largest; default: every face of one image, each on its own)")
    f.add_argument("--detector", default="auto", help="the face detector: auto (MediaPipe's "
                   "dense points when installed and the model has their correspondence, else "
                   "dlib), dlib (68 points, pip install mi_face[detect]) or mediapipe (dense "
                   "points, pip install mi_face[dense])")
    f.add_argument("--model", default="builtin", help="builtin, ict, or an mi_face .npz")
    add_fit_options(f)
    f.add_argument("--fit-focal", action="store_true", help="fit the focal length to the "
                   "landmarks first (from the EXIF or --fov camera, which a prior keeps it "
                   "near): for close photos of unknown focal length")
    f.add_argument("--fov", type=float, help="vertical field of view (degrees; default: the "
                   "photo's EXIF 35 mm equivalent focal length, else 25)")
    f.add_argument("--max-size", type=int, metavar="PX", help="fit larger photos with their "
                   "longer side reduced to this (default 1024; 0: never)")
    f.add_argument("--init", help="a `mi-face train` checkpoint: its encoder's prediction, "
                   "each face framed as its training images were, starts the fit (MoFA + Opt; "
                   "the landmark stage starts from it too); a multi-level network's "
                   "correctives are folded into the fitted model; for a video, the clip's "
                   "identity is the mean of the encoder's over its frames. Committed encoders: "
                   "benchmarks/results/mofa_ict_encoder_run_xz128k.pt (synthetic ICT renders "
                   "only) and mofa_ict_encoder_mixed_300w.pt (also the 300-W photos: research "
                   "use only, see the .md beside it)")
    v = f.add_argument_group("video (one clip or folder of frames)")
    v.add_argument("--start", type=int, default=0, metavar="FRAME", help="first frame fitted "
                   "(frame numbers from 0)")
    v.add_argument("--end", type=int, metavar="FRAME", help="frame after the last fitted "
                   "(default: the clip's end)")
    v.add_argument("--stride", type=int, default=1, metavar="N", help="fit every N-th frame")
    v.add_argument("--keyframes", type=int, default=16, metavar="N", help="frames spread over "
                   "the clip whose landmarks (and images, for Opt) fit its one identity")
    v.add_argument("--no-overlay", action="store_true", help="skip overlay.mp4 and "
                   "contact_sheet.png (the render of every frame)")
    f.add_argument("-o", "--output", required=True, help="output folder (written as a whole "
                   "when the fit ends)")
    f.add_argument("--overwrite", action="store_true", help="replace an output folder that "
                   "already holds files")
    f.add_argument("--json", action="store_true", help="print fit.json to stdout")
    f.set_defaults(func=cmd_fit)


def cmd_fit(args) -> int:
    from ..fitting import Fitter
    from ..fitting.inputs import MAX_FIT_PX
    from ..fitting.photos import fit_each, fit_people, read_people
    from ..model.importers import load_model

    if args.max_size is not None and (args.max_size < 0 or 0 < args.max_size < 16):
        raise ConfigError(f"--max-size must be 0 (never reduce) or at least 16, got "
                          f"{args.max_size}")
    if args.face is not None and (args.face < 0 or args.landmarks):
        raise ConfigError("--face picks a detected face (0 = the largest); it needs no "
                          "--landmarks and a number >= 0")
    settings = settings_from_args(args, fit_focal=args.fit_focal)
    progress = progress_printer(args.json)
    if not args.each and len(args.images) == 1:
        from ..data.video import is_clip

        if is_clip(args.images[0]):
            return _fit_clip(args, settings, progress)
    with output_folder(args.output, args.overwrite) as out:  # checked and locked first
        model = load_model(args.model)
        max_size = MAX_FIT_PX if args.max_size is None else (args.max_size or None)
        det = None
        if not args.landmarks:
            from ..fitting.inputs import fit_detector

            det = fit_detector(args.detector, model)
            if args.detector == "auto":
                progress(f"detector: {det.name}")
            if args.landmark_noise is not None and getattr(det, "dense", False):
                progress(f"note: --landmark-noise sets the noise of 68 landmark points; "
                         f"{det.name}'s dense points, which this fit uses instead, carry "
                         "the noise measured for their correspondence, so it changes nothing "
                         "here (give --detector dlib to fit 68 points)")
        if args.each:
            summary = fit_each(args.images, out, model, settings, args.landmarks, det,
                               args.face, args.fov, max_size, progress,
                               show_bar=not args.json, init=_encoder_start(args.init, model))
        else:
            people, camera = read_people(args.images, args.landmarks, det, model, args.face,
                                         args.fov, max_size, progress)
            init = None
            if args.init:
                from ..nets.inference import Encoder

                encoder = Encoder(args.init)
                if encoder.changes_model:
                    # a multi-level or FML network's start is also a model with the person's
                    # correctives (or learned identity) folded in
                    if len(people) > 1:
                        raise ConfigError(f"--init with a multi-level or FML network starts "
                                          f"one face, but {len(people)} were found; pick one "
                                          "with --face K")
                    start = encoder.predict(model, camera, people[0][1])
                    model = start.model

                    def init(person):
                        return start.codes
                else:
                    def init(person, fitted=model):
                        return encoder.predict(fitted, camera, person).codes

            summaries, failed = fit_people(Fitter(model, camera), people, settings, out, init,
                                           progress)
            summary = summaries[0] if len(people) == 1 else {"faces": summaries,
                                                             "not_fitted": failed}
    if args.each and not summary["faces_fitted"]:
        # the folder is kept (summary.csv says why each image failed), but nothing succeeded
        from ..errors import LandmarkError

        raise LandmarkError(f"no face of the {summary['images']} image(s) was fitted; "
                            f"{Path(args.output) / 'summary.csv'} says why")
    if args.json:
        print_json(summary)
    elif args.each:
        print(f"fitted {summary['faces_fitted']} face(s) of {summary['images']} image(s) into "
              f"{args.output} (summary.csv, contact_sheet.png)")
    else:
        print(f"wrote the fit of {len(summaries)} face(s) to {args.output}")
    return 0



def _fit_clip(args, settings, progress) -> int:
    """`mi-face fit CLIP`: fitting.video's one identity for the clip and its exports."""
    from ..data.video import open_clip
    from ..fitting.inputs import fit_detector
    from ..fitting.video import VideoSettings, fit_clip, write_clip_outputs
    from ..model.importers import load_model

    if args.landmarks or args.fit_focal:
        raise ConfigError("a video is fitted from detected landmarks, with the camera of "
                          "--fov: --landmarks and --fit-focal are for photos")
    max_size = 512 if args.max_size is None else (args.max_size or None)
    video = VideoSettings(start=args.start, end=args.end, stride=args.stride,
                          max_size=max_size, face=args.face or 0, keyframes=args.keyframes)
    clip = open_clip(args.images[0])  # a bad file fails before the output folder exists
    with output_folder(args.output, args.overwrite) as out:
        model = load_model(args.model)
        det = fit_detector(args.detector, model)
        progress(f"{clip.path.name}: {clip.size[0]}x{clip.size[1]}, {clip.fps:g} frames/s, "
                 f"{clip.count or 'unknown number of'} frames; detector: {det.name}")
        with sigterm_interrupts():  # SIGTERM keeps the finished frames, as Ctrl-C does
            fit = fit_clip(clip, model, det, video, settings, args.fov, progress,
                           show_bar=not args.json, init=_encoder_start(args.init, model))
            summary = write_clip_outputs(out, model, clip, fit, video, settings, progress,
                                         show_bar=not args.json, overlay=not args.no_overlay)
    if args.json:
        print_json(summary)
    else:
        print(f"fitted {summary['frames_fitted']} frame(s) of {clip.path.name} into "
              f"{args.output} ({summary['frames_missing']} without the face"
              f"{', interrupted' if fit.interrupted else ''})")
    return 130 if fit.interrupted else 0


def _encoder_start(checkpoint, model):
    """For `fit --each --init` and `fit CLIP --init`: (observations, camera) -> an encoder's
    codes; None
    without a checkpoint. MoFA encoders only: a multi-level or FML network changes the model
    per person, which one run over many people does not."""
    if not checkpoint:
        return None
    from ..nets.inference import Encoder

    encoder = Encoder(checkpoint)
    if encoder.changes_model:
        raise ConfigError("--init with --each or a video takes a MoFA encoder; a multi-level "
                          "or FML network folds each person into the model: fit photos of "
                          "one person without --each")

    def start(person, camera):
        return encoder.predict(model, camera, person).codes

    return start
