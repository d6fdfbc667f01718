"""Building blocks shared by PCPO and GRPCPO: costs, buffers, policies, the projection, the constraint
interface and the source checkpoint."""
