"""Where the released weights come from and on what terms (no torch: the add-on's preferences
show these before torch is installed)."""

PROJECT_PAGE = "https://vcai.mpi-inf.mpg.de/projects/remos/"
WEIGHTS_URL = "https://vcai.mpi-inf.mpg.de/projects/remos/LindyHop_pretrained_weights.zip"
LICENCE = ("The ReMoS weights are the MPI for Informatics' (2024), for non-commercial use only; "
           "they may not be redistributed, so each user downloads them from the project page.")
CONVERTED_NAME = "remos_lindyhop.pt"
