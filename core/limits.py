"""Every resource limit of tidal, in one place, each with its reason.

A request that would pass one of these is refused before any work starts, with the usual one-line
error (``core.errors.InputError``, exit status 2), instead of running for hours or until the kernel
kills it. The limits sit far above any real use; each says what it protects.
"""
from __future__ import annotations

#: Simulated seconds of one run, warm-up included [s]. Twenty minutes of breathing is already far
#: more than a looping clip or a library entry needs; a simulated second costs about 1/20 s of wall
#: time and 0.8 MB of recording (at 60 fps), so the limit bounds a run to about a minute and 1 GB.
MAX_SIMULATED_S = 1200.0

#: Recorded frames of one simulation (seconds x fps): 20 minutes at 60 fps, 10 minutes at 120 fps.
#: The recording holds every frame in memory (about 13 kB each) until it is written.
MAX_FRAMES = 72_000

#: The lowest recording rate [frames/s]: below it a fast breath (panting, 0.5 s) is sampled fewer
#: than five times per breath and its volume measurements alias.
MIN_FPS = 10.0

#: Frames a breath must span at least (fps x breath period), for the simulation's recording and the
#: skin's clip alike: the panting breath at ``MIN_FPS``. Fewer cannot show an inhale and an exhale
#: (the volume measurements alias and the clip's loop is a handful of poses).
MIN_FRAMES_PER_BREATH = 5

#: Simulation steps of one run, warm-up included ((seconds + warm-up) / the anatomy's timestep):
#: ``MAX_SIMULATED_S`` at the 0.2 ms step the paper's explicit Euler integrator needs. A step costs
#: about 70 us, so this bounds a run to about 7 minutes whatever the timestep (1e-5 s would make the
#: 20 minutes of ``MAX_SIMULATED_S`` an hour and a half); the shipped 1/720 s step reaches
#: ``MAX_SIMULATED_S`` first.
MAX_SIMULATION_STEPS = 6_000_000

#: The highest frame rate of a clip or an animated character [frames/s]: beyond every engine's
#: display rate, and each frame of a character's animation is a full copy of its mesh's offsets.
MAX_CLIP_FPS = 240.0

#: Local Dask workers ``tidal library --workers`` starts: each is a process of about 250 MB.
MAX_LOCAL_WORKERS = 64

#: Vertices of the skin mesh (u x v): a 1024 x 1024 grid, far finer than any engine's torso.
MAX_SKIN_VERTICES = 1024 * 1024

#: Skin samples the skin stage holds at once (recorded frames x skin vertices): its positions,
#: normals and tangents are float32, 36 bytes a sample, so this caps them at about 5.4 GB.
MAX_SKIN_SAMPLES = 150_000_000

#: Named fat regions of a skin config (``[[fat.region]]``): each is a pass over the thickness map;
#: a body has a handful of regions worth naming (belly, breasts, back, flanks).
MAX_FAT_REGIONS = 64

#: Texels a side of any texture tidal writes: the largest texture every target engine loads
#: (Unity and Unreal on mobile GPUs, WebGL 2).
MAX_TEXTURE_SIZE = 8192

#: Bytes of a TOML config file, and only regular files are read (not a FIFO or /dev/zero). The
#: largest shipped config is under 20 kB; a library spec of thousands of runs fits in far less.
MAX_CONFIG_BYTES = 1 << 20

#: Runs of one library spec (the product of an entry's grid axes, summed over entries). The
#: breath-space preset has 304; every run is checked and planned before any starts (about 2 ms
#: each, so 20 s at the limit), and index.json and the library sheet list each one.
MAX_LIBRARY_RUNS = 10_000

#: Nesting depth of a TOML config (tables in tables, arrays in arrays). tidal's deepest config is 4
#: levels; Python's parser recurses once per level, so a deep file would otherwise end in a
#: RecursionError.
MAX_TOML_DEPTH = 32

#: Uncompressed bytes of one .npz file, read from its zip headers before anything is decompressed
#: (a deflate bomb of a few MB can declare gigabytes). A 20-minute recording is about 1 GB.
MAX_NPZ_BYTES = 4 << 30

#: Members of one .npz file. tidal's files hold fewer than 40 arrays.
MAX_NPZ_MEMBERS = 256

#: Bytes of a text file ``tidal inspect`` parses whole (.usda, .json; a .usdc is read lazily). A
#: breath.usda is a few MB (3.3 MB for 11 blend shapes of 2600 points); a parser holds a multiple of
#: the text in memory, so this bounds an inspection to a few GB at worst (not measured at the limit).
MAX_INSPECT_TEXT_BYTES = 256 << 20
