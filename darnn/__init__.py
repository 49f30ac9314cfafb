"""darnn: FCN and DA-RNN semantic labelling with KinectFusion mapping (Xiang & Fox, RSS 2017)."""
