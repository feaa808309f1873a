# no logging
