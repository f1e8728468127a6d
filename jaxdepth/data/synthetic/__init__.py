"""The synthetic scene generator: procedural worlds written in the real on-disk formats, so that
every loader runs end to end without a download.

    driving     streets in the KITTI raw layout (the embedded default data), the manifest
    indoor      rooms in the ScanNet export layout with ground-truth meshes
    ambiguous   the indoor rooms' ambiguous style: blank structure photometry cannot place
    walls       where boxes go along a room's walls
    street      the street world's geometry (buildings, cars, trees, ...)
    render      the ray caster: images, exact depth, material ids, velodyne scans
    textures    procedural and photographic textures
    kitti_files KITTI file writers (calibration, oxts, velodyne, timestamps)
"""
