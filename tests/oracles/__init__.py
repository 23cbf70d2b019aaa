"""Independent textbook implementations the production kernels are compared with."""
