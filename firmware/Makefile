# Host build of the protocol core's and the control loop's unit tests: `make -C firmware test`.
# Output goes under the crate's target/ directory, which git ignores.
CC ?= gcc
CFLAGS ?= -std=c99 -pedantic -Wall -Wextra -Werror -Wconversion -Wshadow -O2
BUILD ?= ../target/firmware

test: $(BUILD)/test_protocol $(BUILD)/test_control
	$(BUILD)/test_protocol test/vectors.txt
	$(BUILD)/test_control test/control_vectors.bin

$(BUILD)/test_protocol: ppy_protocol.c ppy_protocol.h test/test_protocol.c
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -I. -o $@ ppy_protocol.c test/test_protocol.c

$(BUILD)/test_control: ppy_control.c ppy_control.h test/test_control.c
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -I. -o $@ ppy_control.c test/test_control.c -lm

clean:
	rm -rf $(BUILD)

.PHONY: test clean
