"""Motion capture on the host, the ground truth of the bending angle: frames and series of poses
(:mod:`~pneumarc.mocap.frames`), a live NatNet stream (:mod:`~pneumarc.mocap.natnet_client`; its URL
:mod:`~pneumarc.mocap.natnet_url`, its packets ``natnet_decode``, ``natnet_bitstream``), Motive's CSV
export read and written (:mod:`~pneumarc.mocap.motive_csv`), Eq. 3 (:mod:`~pneumarc.mocap.angle`) and
mocap onto the tick grid (:mod:`~pneumarc.mocap.resample`).
"""
