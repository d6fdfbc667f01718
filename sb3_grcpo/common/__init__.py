"""Building blocks shared by PCPO and GRPCPO: buffers, policies, projection, constraints, risk map."""
