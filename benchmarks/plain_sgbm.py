"""The baseline of `hawkstereo bench cost`: what an OpenCV user writes for one rectified pair.

    python benchmarks/plain_sgbm.py LEFT RIGHT OUT.png NDISP

Reads the pair, runs SGBM 3-way (the project's defaults, `hawkstereo params`: 5 px window, P1 = 8 x 5^2, P2 = 32 x 5^2, ...),
writes the disparity as a colour PNG (what `hawkstereo depth` writes as disparity.png).
"""

import sys

import cv2
import numpy as np


def main(left: str, right: str, out: str, ndisp: int) -> None:
    grey_l, grey_r = cv2.imread(left, cv2.IMREAD_GRAYSCALE), cv2.imread(right, cv2.IMREAD_GRAYSCALE)
    block = 5
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=ndisp,
        blockSize=block,
        P1=8 * block * block,
        P2=32 * block * block,
        disp12MaxDiff=1,
        preFilterCap=63,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    disparity = sgbm.compute(grey_l, grey_r).astype(np.float32) / 16.0
    scaled = np.clip(disparity / ndisp * 255.0, 0, 255).astype(np.uint8)
    cv2.imwrite(out, cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]))
