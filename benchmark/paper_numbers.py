"""The paper's published numbers (Xiang & Fox, RSS 2017), for the report beside ours.

Table 3 is the ShapeNet Scene protocol this toolkit generates; Tables 1 and 4 are on the real RGB-D
Scene dataset (other classes), shown for their mean and method ordering only.
"""

# Table 3 (ShapeNet Scene), pixel IoU in percent: (method, input) -> {class: IoU}
TABLE3 = {
    ("fcn", "rgb"): dict(background=99.1, bottle=79.8, can=64.5, cap=81.3, keyboard=90.2, monitor=87.7, mug=68.9, table=94.9, mean=83.3),
    ("fcn", "depth"): dict(background=99.0, bottle=80.8, can=83.7, cap=85.3, keyboard=88.9, monitor=90.7, mug=84.9, table=93.7, mean=88.4),
    ("fcn", "normal"): dict(background=98.1, bottle=76.8, can=53.2, cap=87.4, keyboard=91.3, monitor=90.8, mug=66.4, table=91.5, mean=82.0),
    ("fcn", "rgbd"): dict(background=99.4, bottle=81.3, can=67.1, cap=83.1, keyboard=91.3, monitor=92.2, mug=70.7, table=96.0, mean=85.1),
    ("darnn", "rgb"): dict(background=99.5, bottle=84.8, can=65.2, cap=84.6, keyboard=91.2, monitor=91.2, mug=70.5, table=95.8, mean=85.3),
    ("darnn", "depth"): dict(background=99.3, bottle=86.1, can=84.6, cap=87.9, keyboard=90.6, monitor=92.8, mug=85.0, table=95.1, mean=90.2),
    ("darnn", "normal"): dict(background=98.8, bottle=83.1, can=81.1, cap=91.1, keyboard=91.6, monitor=93.9, mug=81.2, table=94.2, mean=89.4),
    ("darnn", "rgbd"): dict(background=99.5, bottle=84.5, can=66.9, cap=83.6, keyboard=92.4, monitor=93.2, mug=70.6, table=96.3, mean=85.9),
}

# Table 1 (RGB-D Scene, RGB input): mean pixel IoU in percent
TABLE1_MEAN = {"fcn8s": 78.7, "fcn": 85.8, "gru": 86.4, "darnn": 90.1}

# Table 4 (RGB-D Scene): DA-RNN RGB-D 3D point precision / recall, mean in percent
TABLE4_MEAN = {"precision": 95.2, "recall": 92.4}

# "The overall labeling and reconstruction process runs at 5fps" (on a GPU)
SYSTEM_FPS = 5.0
