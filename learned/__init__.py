"""learned: the GEN-SLAM topo-CNN and paired conditional VAE, trained on geometric outputs."""
