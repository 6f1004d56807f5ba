"""Dataset tools for FeelWorld: raw Imeta-Y1 recordings to LeRobot datasets.

Modules:
    errors        RawDataError: every bad-input error names the file, the field, expected and found.
    raw           the reader interface (RawReader) and the in-memory raw episode (RawEpisode).
    imeta_layout  the Imeta-Y1 HDF5 layout and its tactile extension, as constants.
    imeta_hdf5    ImetaHdf5Reader, the reader for that layout.
    readers       the registry of raw layouts (name -> reader).
    resample      pure functions: 30 Hz streams -> the output rate (time grid, labels, actions).
    episode       one raw episode -> LeRobot frames (validation, decoding, downsampling).
    journal       WriterSession: the crash-safe writer every dataset writer uses (root lock,
                  source identity, commit / rollback, resume).
    convert       feelworld-convert (driver and CLI).
    synth         feelworld-synth, synthetic recordings in the raw layout.
    v21           export of a converted v3.0 dataset to the v2.1 layout.
    hub           dataset card and Hub push.
    cache_latents feelworld-cache-latents.
    viz           feelworld-viz, a rerun viewer with tactile clouds, contact and slip.

Nothing in `lerobot_feelworld` imports this package; this package reads the data contract
from `lerobot_feelworld.features`.
"""
