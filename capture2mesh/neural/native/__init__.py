"""C kernels of the neural library, compiled on first use with the machine's C compiler."""
